//! TLS for both listeners (rustls with the ring provider) and for our clients: certificate
//! files read and checked once at start-up, optional mutual TLS against a client CA, and the
//! HTTP side's accept loop (axum has no TLS of its own), which runs handshakes concurrently with
//! a time limit so a stalled handshake never blocks the next connection.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::{TcpListener, TcpStream};
use tokio_rustls::rustls;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use tokio_util::sync::CancellationToken;

use crate::service::config::ServeConfig;

/// How long a client may take to finish its TLS handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Handshaken HTTP connections waiting for axum to take them.
const ACCEPTED_BACKLOG: usize = 64;

/// A TLS set-up or connection that failed, naming the setting (or flag) at fault.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{setting} {path}: {source}")]
    Read {
        setting: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("{setting}: not a PEM certificate file ({detail})")]
    NotPem {
        setting: &'static str,
        detail: String,
    },
    #[error("{setting}: no CERTIFICATE block in the file")]
    NoCertificate { setting: &'static str },
    #[error("{setting}: no usable private key ({detail})")]
    NoKey {
        setting: &'static str,
        detail: String,
    },
    #[error("{setting}: a certificate is not a usable CA ({detail})")]
    NotCa {
        setting: &'static str,
        detail: String,
    },
    #[error("{key} does not fit {cert}: {detail}")]
    KeyMismatch {
        key: &'static str,
        cert: &'static str,
        detail: String,
    },
    /// rustls refused the configuration (`context` says which part).
    #[error("{context}: {detail}")]
    Config {
        context: &'static str,
        detail: String,
    },
    #[error("--cert and --key go together")]
    CertWithoutKey,
    #[error("server name {name:?}: {detail}")]
    ServerName { name: String, detail: String },
    #[error("connecting to {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("TLS handshake with {addr}: {source}")]
    Handshake {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the listener has no address: {0}")]
    NoAddress(std::io::Error),
}

fn config_error(context: &'static str) -> impl Fn(rustls::Error) -> TlsError {
    move |e| TlsError::Config {
        context,
        detail: e.to_string(),
    }
}

/// The PEM files of a TLS set-up, read and parsed.
#[derive(Clone)]
pub struct TlsFiles {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
    pub client_ca_pem: Option<Vec<u8>>,
}

fn read(setting: &'static str, path: &str) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        setting,
        path: path.to_string(),
        source,
    })
}

fn certs(setting: &'static str, pem: &[u8]) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let certs: Vec<_> = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<_, _>>()
        .map_err(|e| TlsError::NotPem {
            setting,
            detail: e.to_string(),
        })?;
    if certs.is_empty() {
        return Err(TlsError::NoCertificate { setting });
    }
    Ok(certs)
}

fn key(setting: &'static str, pem: &[u8]) -> Result<PrivateKeyDer<'static>, TlsError> {
    PrivateKeyDer::from_pem_slice(pem).map_err(|e| TlsError::NoKey {
        setting,
        detail: e.to_string(),
    })
}

/// ring rather than aws-lc-rs (no C++/cmake toolchain in the build). rustls marks ring's
/// provider deprecated only because it lacks post-quantum key exchange.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn roots(setting: &'static str, pem: &[u8]) -> Result<rustls::RootCertStore, TlsError> {
    let mut roots = rustls::RootCertStore::empty();
    for c in certs(setting, pem)? {
        roots.add(c).map_err(|e| TlsError::NotCa {
            setting,
            detail: e.to_string(),
        })?;
    }
    Ok(roots)
}

impl TlsFiles {
    /// The files the settings name, or `None` for plaintext.
    ///
    /// # Errors
    /// An unreadable file, a file without a certificate or key, or a key that does not match
    /// the certificate, by setting name.
    pub fn from_config(c: &ServeConfig) -> Result<Option<TlsFiles>, TlsError> {
        let (Some(cert), Some(key_path)) = (&c.tls_cert, &c.tls_key) else {
            return Ok(None);
        };
        let files = TlsFiles {
            cert_pem: read("tls_cert", cert)?,
            key_pem: read("tls_key", key_path)?,
            client_ca_pem: c
                .tls_client_ca
                .as_deref()
                .map(|p| read("tls_client_ca", p))
                .transpose()?,
        };
        // Building the rustls config checks every file and that key and certificate match.
        files.server_config(&[])?;
        Ok(Some(files))
    }

    /// A rustls server configuration offering these ALPN protocols.
    ///
    /// # Errors
    /// As [`TlsFiles::from_config`].
    pub fn server_config(&self, alpn: &[&[u8]]) -> Result<rustls::ServerConfig, TlsError> {
        let chain = certs("tls_cert", &self.cert_pem)?;
        let key = key("tls_key", &self.key_pem)?;
        let builder = rustls::ServerConfig::builder_with_provider(provider())
            .with_safe_default_protocol_versions()
            .map_err(config_error("TLS"))?;
        let builder = match &self.client_ca_pem {
            Some(pem) => {
                let verifier = rustls::server::WebPkiClientVerifier::builder_with_provider(
                    Arc::new(roots("tls_client_ca", pem)?),
                    provider(),
                )
                .build()
                .map_err(|e| TlsError::Config {
                    context: "tls_client_ca",
                    detail: e.to_string(),
                })?;
                builder.with_client_cert_verifier(verifier)
            }
            None => builder.with_no_client_auth(),
        };
        let mut config =
            builder
                .with_single_cert(chain, key)
                .map_err(|e| TlsError::KeyMismatch {
                    key: "tls_key",
                    cert: "tls_cert",
                    detail: e.to_string(),
                })?;
        config.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
        Ok(config)
    }

    /// tonic's TLS settings for the gRPC listener (same files, same handshake limit).
    pub fn grpc_config(&self) -> tonic::transport::ServerTlsConfig {
        let mut c = tonic::transport::ServerTlsConfig::new()
            .identity(tonic::transport::Identity::from_pem(
                &self.cert_pem,
                &self.key_pem,
            ))
            .timeout(HANDSHAKE_TIMEOUT);
        if let Some(ca) = &self.client_ca_pem {
            c = c.client_ca_root(tonic::transport::Certificate::from_pem(ca));
        }
        c
    }
}

/// The HTTP listener behind TLS, as an axum listener: a background task accepts TCP
/// connections and runs each handshake in its own task; finished ones queue for axum. A failed
/// or timed-out handshake is logged at debug level and dropped.
pub struct TlsListener {
    accepted: tokio::sync::mpsc::Receiver<(tokio_rustls::server::TlsStream<TcpStream>, SocketAddr)>,
    local_addr: SocketAddr,
}

impl TlsListener {
    /// Starts accepting on `tcp` until `stop` is cancelled.
    ///
    /// # Errors
    /// The TLS configuration does not build, or the socket has no address.
    pub fn start(
        tcp: TcpListener,
        files: &TlsFiles,
        stop: CancellationToken,
    ) -> Result<TlsListener, TlsError> {
        let config = files.server_config(&[b"h2", b"http/1.1"])?;
        let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(config));
        let local_addr = tcp.local_addr().map_err(TlsError::NoAddress)?;
        let (tx, rx) = tokio::sync::mpsc::channel(ACCEPTED_BACKLOG);
        tokio::spawn(async move {
            loop {
                let (stream, peer) = tokio::select! {
                    _ = stop.cancelled() => break,
                    r = tcp.accept() => match r {
                        Ok(x) => x,
                        Err(e) => {
                            // Out of descriptors and the like: back off, keep serving.
                            tracing::warn!(error = %e, "HTTPS accept failed");
                            tokio::time::sleep(Duration::from_millis(50)).await;
                            continue;
                        }
                    },
                };
                let _ = stream.set_nodelay(true);
                let acceptor = acceptor.clone();
                let tx = tx.clone();
                tokio::spawn(async move {
                    match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(stream)).await {
                        Ok(Ok(tls)) => {
                            let _ = tx.send((tls, peer)).await;
                        }
                        Ok(Err(e)) => tracing::debug!(%peer, error = %e, "TLS handshake failed"),
                        Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
                    }
                });
            }
        });
        Ok(TlsListener {
            accepted: rx,
            local_addr,
        })
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.accepted.recv().await {
            Some(x) => x,
            // The accept loop has stopped (shutdown): nothing more will come.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local_addr)
    }
}

/// A client's TLS material: the CA that signed the server, and optionally a client identity.
#[derive(Clone, Default)]
pub struct ClientTls {
    pub ca_pem: Option<Vec<u8>>,
    pub cert_pem: Option<Vec<u8>>,
    pub key_pem: Option<Vec<u8>>,
}

impl ClientTls {
    /// Reads the files; all `None` gives `None` (plaintext, or https with no extra CA).
    ///
    /// # Errors
    /// An unreadable file, or a certificate without its key.
    pub fn from_paths(
        ca: Option<&str>,
        cert: Option<&str>,
        key: Option<&str>,
    ) -> Result<Option<ClientTls>, TlsError> {
        if cert.is_some() != key.is_some() {
            return Err(TlsError::CertWithoutKey);
        }
        if ca.is_none() && cert.is_none() {
            return Ok(None);
        }
        Ok(Some(ClientTls {
            ca_pem: ca.map(|p| read("--ca", p)).transpose()?,
            cert_pem: cert.map(|p| read("--cert", p)).transpose()?,
            key_pem: key.map(|p| read("--key", p)).transpose()?,
        }))
    }

    /// tonic's client TLS settings for this material.
    pub fn grpc_config(&self) -> tonic::transport::ClientTlsConfig {
        let mut c = tonic::transport::ClientTlsConfig::new();
        if let Some(ca) = &self.ca_pem {
            c = c.ca_certificate(tonic::transport::Certificate::from_pem(ca));
        }
        if let (Some(cert), Some(key)) = (&self.cert_pem, &self.key_pem) {
            c = c.identity(tonic::transport::Identity::from_pem(cert, key));
        }
        c
    }

    /// A rustls client configuration (for HTTPS: the probe and the tests).
    ///
    /// # Errors
    /// A file without a certificate or key.
    pub fn client_config(&self) -> Result<rustls::ClientConfig, TlsError> {
        let mut roots = rustls::RootCertStore::empty();
        if let Some(ca) = &self.ca_pem {
            roots = self::roots("--ca", ca)?;
        }
        let b = rustls::ClientConfig::builder_with_provider(provider())
            .with_safe_default_protocol_versions()
            .map_err(config_error("TLS"))?
            .with_root_certificates(roots);
        match (&self.cert_pem, &self.key_pem) {
            (Some(c), Some(k)) => b
                .with_client_auth_cert(certs("--cert", c)?, key("--key", k)?)
                .map_err(|e| TlsError::KeyMismatch {
                    key: "--key",
                    cert: "--cert",
                    detail: e.to_string(),
                }),
            _ => Ok(b.with_no_client_auth()),
        }
    }
}

/// Opens a TLS connection to `host:port` (the name checked against the server certificate).
///
/// # Errors
/// Connection, handshake or certificate failures, described.
pub async fn connect_tls(
    addr: SocketAddr,
    server_name: &str,
    tls: &ClientTls,
) -> Result<tokio_rustls::client::TlsStream<TcpStream>, TlsError> {
    let connector = tokio_rustls::TlsConnector::from(Arc::new(tls.client_config()?));
    let name = ServerName::try_from(server_name.to_string()).map_err(|e| TlsError::ServerName {
        name: server_name.to_string(),
        detail: e.to_string(),
    })?;
    let tcp = TcpStream::connect(addr)
        .await
        .map_err(|source| TlsError::Connect { addr, source })?;
    connector
        .connect(name, tcp)
        .await
        .map_err(|source| TlsError::Handshake { addr, source })
}
