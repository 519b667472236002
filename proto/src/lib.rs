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

pub mod client {
    //! Connecting to a learner: one place for the timeouts, `TCP_NODELAY`,
    //! the message-size limit and the bearer token.

    use std::time::Duration;

    use tonic::service::interceptor::InterceptedService;
    use tonic::transport::{Channel, Endpoint};

    use crate::auth::Bearer;
    use crate::v1::learner_client::LearnerClient;

    /// Largest message either side sends or accepts, bytes (the learner
    /// service uses the same limit).
    pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

    /// A Learner client with the bearer token attached.
    pub type Client = LearnerClient<InterceptedService<Channel, Bearer>>;

    /// Why a connection could not be made.
    #[derive(Debug, thiserror::Error)]
    pub enum ConnectError {
        /// The URL does not parse.
        #[error("bad learner URL {url}: {reason}")]
        BadUrl {
            /// The URL given.
            url: String,
            /// The parser's complaint.
            reason: String,
        },
        /// Nothing answered, or the connection failed.
        #[error("cannot reach the learner at {url}: {reason}")]
        Unreachable {
            /// The URL given.
            url: String,
            /// The transport error and its causes, each named once (see
            /// [`cause_chain`]).
            reason: String,
        },
        /// The token cannot go in a header.
        #[error("{0}")]
        BadToken(String),
    }

    /// The messages of `error` and its sources joined by `: `, each message
    /// once: tonic and hyper wrap an error in a type that prints the inner
    /// message and also returns the inner error as its source, which would
    /// otherwise print as `transport error: transport error: tcp connect
    /// error: tcp connect error: ...`.
    pub fn cause_chain(error: &(dyn std::error::Error + 'static)) -> String {
        let mut parts: Vec<String> = Vec::new();
        let mut next = Some(error);
        while let Some(e) = next {
            let message = e.to_string();
            if parts.last() != Some(&message) {
                parts.push(message);
            }
            next = e.source();
        }
        parts.join(": ")
    }

    /// Connects to the learner at `url` (3 s timeout, no Nagle delay).
    pub async fn connect(url: &str, token: Option<&str>) -> Result<Client, ConnectError> {
        let channel = Endpoint::from_shared(url.to_owned())
            .map_err(|e| ConnectError::BadUrl { url: url.to_owned(), reason: e.to_string() })?
            .connect_timeout(Duration::from_secs(3))
            .tcp_nodelay(true)
            .connect()
            .await
            .map_err(|error| ConnectError::Unreachable { url: url.to_owned(), reason: cause_chain(&error) })?;
        let bearer = Bearer::new(token).map_err(ConnectError::BadToken)?;
        Ok(LearnerClient::with_interceptor(channel, bearer)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES))
    }
}
