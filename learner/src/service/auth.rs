//! The token check: with a token configured, every `Learner` request must
//! carry `authorization: Bearer <token>` (the health service, on either
//! port, has no check).

use std::sync::Arc;

use tonic::{Request, Status};

/// Checks `authorization: Bearer <token>` on every request when a token is
/// configured.
#[derive(Clone)]
pub(super) struct Auth(Option<Arc<str>>);

impl Auth {
    /// The check of `token` (`None`: every request passes).
    pub(super) fn new(token: Option<&str>) -> Auth {
        Auth(token.map(Arc::from))
    }
}

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, request: Request<()>) -> std::result::Result<Request<()>, Status> {
        let Some(token) = &self.0 else { return Ok(request) };
        let given = request.metadata().get("authorization").and_then(|v| v.to_str().ok());
        match given.and_then(|v| v.strip_prefix("Bearer ")) {
            Some(t) if t == &**token => Ok(request),
            _ => Err(Status::unauthenticated("missing or wrong auth token")),
        }
    }
}
