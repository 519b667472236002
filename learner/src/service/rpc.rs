//! The tonic `Learner` service: each RPC unwraps its request and hands it
//! to the module of its concern (`admission`, `grpc_plane`, `status`,
//! `checkpoints`), so this file is only the map from the wire to them.

use std::sync::Arc;

use eeac_proto::v1;
use eeac_proto::v1::learner_server::Learner as LearnerRpc;
use tonic::{Request, Response, Status, Streaming};

use super::checkpoints::watch_checkpoints;
use super::grpc_plane::{Tracked, watch_parameters};
use super::{BoxStream, Shared};

/// The tonic service.
pub(super) struct Service(pub(super) Arc<Shared>);

#[tonic::async_trait]
impl LearnerRpc for Service {
    async fn register(
        &self,
        request: Request<v1::ActorHello>,
    ) -> std::result::Result<Response<v1::Assignment>, Status> {
        self.0.register(request.into_inner()).map(Response::new)
    }

    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryChunk>>,
    ) -> std::result::Result<Response<v1::PushSummary>, Status> {
        self.0.push_trajectories(request.into_inner()).await.map(Response::new)
    }

    type WatchParametersStream = Tracked;

    async fn watch_parameters(
        &self,
        request: Request<v1::WatchRequest>,
    ) -> std::result::Result<Response<Self::WatchParametersStream>, Status> {
        Ok(Response::new(watch_parameters(&self.0, request.into_inner().actor_id)))
    }

    async fn get_status(
        &self,
        _request: Request<v1::StatusRequest>,
    ) -> std::result::Result<Response<v1::Status>, Status> {
        Ok(Response::new(self.0.status()))
    }

    async fn report_evaluation(
        &self,
        request: Request<v1::Evaluation>,
    ) -> std::result::Result<Response<v1::ReportEvaluationReply>, Status> {
        self.0.report_evaluation(request.into_inner())?;
        Ok(Response::new(v1::ReportEvaluationReply {}))
    }

    async fn list_checkpoints(
        &self,
        _request: Request<v1::ListCheckpointsRequest>,
    ) -> std::result::Result<Response<v1::CheckpointList>, Status> {
        self.0.list_checkpoints().await.map(Response::new)
    }

    type GetCheckpointStream = BoxStream<v1::CheckpointChunk>;

    async fn get_checkpoint(
        &self,
        request: Request<v1::GetCheckpointRequest>,
    ) -> std::result::Result<Response<Self::GetCheckpointStream>, Status> {
        self.0.get_checkpoint(request.into_inner().which).await.map(Response::new)
    }

    type WatchCheckpointsStream = BoxStream<v1::CheckpointEvent>;

    async fn watch_checkpoints(
        &self,
        request: Request<v1::WatchCheckpointsRequest>,
    ) -> std::result::Result<Response<Self::WatchCheckpointsStream>, Status> {
        Ok(Response::new(watch_checkpoints(&self.0, request.into_inner().after_step)))
    }
}
