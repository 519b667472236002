//! TLS of the learner's gRPC server (rustls, through tonic): the
//! certificate it presents and, when a client CA is given, mutual TLS, where
//! every client must present a certificate that chains to that CA.
//!
//! The files are read and checked when the service starts, so a missing or
//! malformed file is an error before the port opens, never a server that
//! refuses every handshake.

use std::path::{Path, PathBuf};

use tonic::transport::{Certificate, Identity, ServerTlsConfig};

use crate::error::{LearnerError, Result};

/// The learner's TLS material: PEM files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServerTls {
    /// The certificate chain the learner presents; its names must include
    /// the host clients put in their `https://` URL.
    pub cert: PathBuf,
    /// The private key of [`ServerTls::cert`].
    pub key: PathBuf,
    /// The CA client certificates must chain to: mutual TLS. `None`: any
    /// client may connect (the token, if any, still applies).
    pub client_ca: Option<PathBuf>,
}

/// Reads a PEM file, refusing one that holds no PEM block.
fn read_pem(path: &Path, what: &'static str) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(LearnerError::io(what, path))?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(LearnerError::Tls(format!("{} is not a PEM file", path.display())));
    }
    Ok(bytes)
}

impl ServerTls {
    /// The tonic server configuration of these files.
    pub fn config(&self) -> Result<ServerTlsConfig> {
        let cert = read_pem(&self.cert, "cannot read the TLS certificate")?;
        let key = read_pem(&self.key, "cannot read the TLS key")?;
        let mut config = ServerTlsConfig::new().identity(Identity::from_pem(cert, key));
        if let Some(ca) = &self.client_ca {
            let ca = read_pem(ca, "cannot read the client CA certificate")?;
            config = config.client_ca_root(Certificate::from_pem(ca)).client_auth_optional(false);
        }
        Ok(config)
    }
}
