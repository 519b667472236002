//! The `eeac.v1` gRPC protocol: the generated prost/tonic types, and the
//! conversions between wire messages and the domain types of `eeac-common`.
//! This is the only crate that knows prost and tonic message types.

#[allow(missing_docs, clippy::all)]
pub mod v1 {
    //! Generated from `proto/eeac/v1/learner.proto`.
    tonic::include_proto!("eeac.v1");
}

pub mod convert;

pub use convert::WireError;

pub mod auth {
    //! The bearer token every RPC carries when the learner requires one
    //! (`authorization: Bearer <token>`).

    use tonic::metadata::{Ascii, MetadataValue};

    /// A client interceptor that adds the token, if any, to every call.
    #[derive(Clone, Debug, Default)]
    pub struct Bearer(Option<MetadataValue<Ascii>>);

    impl Bearer {
        /// An interceptor for `token` (`None`: adds nothing). Fails if the
        /// token is not printable ASCII.
        pub fn new(token: Option<&str>) -> Result<Bearer, String> {
            token
                .map(|t| format!("Bearer {t}").parse().map_err(|_| "the auth token is not printable ASCII".to_owned()))
                .transpose()
                .map(Bearer)
        }
    }

    impl tonic::service::Interceptor for Bearer {
        fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
            if let Some(v) = &self.0 {
                request.metadata_mut().insert("authorization", v.clone());
            }
            Ok(request)
        }
    }
}
