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
    //! the message-size limit, TLS and the bearer token.
    //!
    //! The URL's scheme picks the transport: `http://` is plaintext (the
    //! loopback default), `https://` is TLS (rustls), verified against the
    //! CA of [`ClientTls::ca`] only (no system roots: a cluster's learner
    //! has a certificate from the cluster's own CA). The name checked is the
    //! URL's host. A client certificate ([`ClientTls::cert`] and
    //! [`ClientTls::key`]) is presented when given, for a learner that
    //! requires mutual TLS.

    use std::path::{Path, PathBuf};
    use std::time::Duration;

    use tonic::service::interceptor::InterceptedService;
    use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

    use crate::auth::Bearer;
    use crate::v1::learner_client::LearnerClient;

    /// Largest message either side sends or accepts, bytes (the learner
    /// service uses the same limit).
    pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

    /// A Learner client with the bearer token attached.
    pub type Client = LearnerClient<InterceptedService<Channel, Bearer>>;

    /// TLS material of a client: PEM files.
    #[derive(Clone, Debug, Default, PartialEq, Eq)]
    pub struct ClientTls {
        /// The CA certificate the learner's certificate must chain to
        /// (required for `https://`).
        pub ca: Option<PathBuf>,
        /// This client's certificate chain, for mutual TLS.
        pub cert: Option<PathBuf>,
        /// The private key of [`ClientTls::cert`].
        pub key: Option<PathBuf>,
    }

    impl ClientTls {
        /// Whether any TLS material was given.
        pub fn is_empty(&self) -> bool {
            self.ca.is_none() && self.cert.is_none() && self.key.is_none()
        }
    }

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
        /// The TLS flags do not fit the URL, or their files are unusable.
        #[error("TLS: {0}")]
        Tls(String),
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

    /// A hint for a call that failed because the learner closed the
    /// connection at once, which is how a TLS learner answers a plaintext
    /// client, and a mutual-TLS learner a client without a certificate it
    /// accepts (TLS 1.3 reports that only after the handshake); `None` for
    /// any other failure.
    pub fn closed_hint(status: &tonic::Status) -> Option<&'static str> {
        if !matches!(
            status.code(),
            tonic::Code::Unknown | tonic::Code::Cancelled | tonic::Code::Unavailable | tonic::Code::Internal
        ) {
            return None;
        }
        // Only failures of the connection itself (a handler's own error has
        // no transport cause). A plaintext client may also read the TLS
        // alert as a malformed HTTP/2 frame.
        let source = std::error::Error::source(status)?;
        let chain = cause_chain(source).to_lowercase();
        [
            "broken pipe",
            "connection closed",
            "connection reset",
            "operation was canceled",
            "fatal alert",
            "frame with invalid size",
        ]
        .iter()
        .any(|s| chain.contains(s))
        .then_some(
            "the learner closed the connection: if it serves TLS, use an https:// URL with --tls-ca; if it \
                 requires client certificates (mutual TLS), pass --tls-cert and --tls-key signed by its client CA",
        )
    }

    /// What went wrong in a failed call, once: the status's message and
    /// its causes (without the debug form that `Status` displays).
    pub fn status_detail(status: &tonic::Status) -> String {
        match std::error::Error::source(status) {
            Some(source) => cause_chain(source),
            None => status.message().to_owned(),
        }
    }

    /// Reads a PEM file named by a TLS flag.
    fn read_pem(path: &Path, what: &str) -> Result<Vec<u8>, ConnectError> {
        let bytes = std::fs::read(path)
            .map_err(|e| ConnectError::Tls(format!("cannot read the {what} {}: {e}", path.display())))?;
        if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
            return Err(ConnectError::Tls(format!("the {what} {} is not a PEM file", path.display())));
        }
        Ok(bytes)
    }

    /// How often a client pings the learner over an open connection.
    pub const KEEPALIVE_EVERY: Duration = Duration::from_secs(5);

    /// How long a client waits for the answer to a ping before it drops
    /// the connection.
    pub const KEEPALIVE_TIMEOUT: Duration = Duration::from_secs(10);

    /// The rustls configuration for `url`, or `None` for plaintext; refuses
    /// TLS flags that do not fit the URL.
    pub fn tls_config(url: &str, tls: &ClientTls) -> Result<Option<ClientTlsConfig>, ConnectError> {
        let https = url.starts_with("https://");
        if !https {
            if !tls.is_empty() {
                return Err(ConnectError::Tls(format!(
                    "TLS files were given but {url} is plaintext: use an https:// URL"
                )));
            }
            return Ok(None);
        }
        let ca = tls.ca.as_deref().ok_or_else(|| {
            ConnectError::Tls(format!("{url} is https: pass --tls-ca, the CA certificate that signed the learner's"))
        })?;
        let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read_pem(ca, "CA certificate")?));
        match (&tls.cert, &tls.key) {
            (Some(cert), Some(key)) => {
                config =
                    config.identity(Identity::from_pem(read_pem(cert, "certificate")?, read_pem(key, "private key")?));
            }
            (None, None) => {}
            _ => return Err(ConnectError::Tls("--tls-cert and --tls-key go together".into())),
        }
        Ok(Some(config))
    }

    /// A channel to `url` (3 s timeout, no Nagle delay, TLS for `https://`).
    /// It pings the learner every [`KEEPALIVE_EVERY`] and drops a
    /// connection whose ping has no answer within [`KEEPALIVE_TIMEOUT`]: a
    /// host that lost its network, or came back on it with another address,
    /// would otherwise wait on a dead connection until TCP gives up
    /// (minutes), instead of reconnecting.
    pub async fn channel(url: &str, tls: &ClientTls) -> Result<Channel, ConnectError> {
        let mut endpoint = Endpoint::from_shared(url.to_owned())
            .map_err(|e| ConnectError::BadUrl { url: url.to_owned(), reason: e.to_string() })?
            .connect_timeout(Duration::from_secs(3))
            .http2_keep_alive_interval(KEEPALIVE_EVERY)
            .keep_alive_timeout(KEEPALIVE_TIMEOUT)
            .keep_alive_while_idle(true)
            .tcp_nodelay(true);
        if let Some(config) = tls_config(url, tls)? {
            endpoint = endpoint.tls_config(config).map_err(|e| ConnectError::Tls(cause_chain(&e)))?;
        }
        endpoint
            .connect()
            .await
            .map_err(|error| ConnectError::Unreachable { url: url.to_owned(), reason: cause_chain(&error) })
    }

    /// Connects to the learner at `url` (see [`channel`]) with the bearer
    /// token, if any.
    pub async fn connect(url: &str, token: Option<&str>, tls: &ClientTls) -> Result<Client, ConnectError> {
        let bearer = Bearer::new(token).map_err(ConnectError::BadToken)?;
        let channel = channel(url, tls).await?;
        Ok(LearnerClient::with_interceptor(channel, bearer)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES))
    }
}
