//! `rsu healthcheck`: asks a running daemon's `/healthz` (or `/readyz`) and exits 0 only on
//! 200. Blocking HTTP/1.1 over `std::net` with timeouts, so a container `HEALTHCHECK` can run
//! the binary itself without curl in the image.
//!
//! A daemon configured for TLS speaks nothing else, so the probe then speaks TLS too. It runs
//! beside the daemon with the same configuration and probes a loopback address, which the
//! certificate need not name: instead of a name it checks that the peer presents exactly the
//! first certificate of `server.tls_cert_file` (and proves it holds its key, as in any
//! handshake).

use super::app::crypto_provider;
use crate::config::ServerConfig;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::time::Duration;
use tokio_rustls::rustls;
use tokio_rustls::rustls::client::danger::{
    HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier,
};
use tokio_rustls::rustls::crypto::WebPkiSupportedAlgorithms;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use tokio_rustls::rustls::{DigitallySignedStruct, SignatureScheme};

/// Why the check failed.
#[derive(Debug, thiserror::Error)]
pub enum HealthError {
    #[error("cannot resolve {0}")]
    Resolve(String),
    #[error("cannot reach {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} answered {status}")]
    Status { path: String, status: String },
    #[error("server.tls_cert_file {path}: {reason}")]
    Certificate { path: String, reason: String },
    #[error("TLS: {0}")]
    Tls(#[from] rustls::Error),
}

/// How the probe speaks to the daemon.
#[derive(Debug, Clone)]
pub enum Transport {
    Plain,
    /// TLS, trusting exactly this certificate (the daemon's own).
    Tls(CertificateDer<'static>),
}

impl Transport {
    /// The transport of a daemon with this configuration: TLS pinned to the first certificate
    /// of `tls_cert_file` when TLS is configured, plain HTTP otherwise.
    pub fn of(cfg: &ServerConfig) -> Result<Transport, HealthError> {
        if !cfg.tls() {
            return Ok(Transport::Plain);
        }
        let path = &cfg.tls_cert_file;
        let bad = |reason: String| HealthError::Certificate {
            path: path.clone(),
            reason,
        };
        let first = CertificateDer::pem_file_iter(path)
            .map_err(|e| bad(e.to_string()))?
            .next()
            .ok_or_else(|| bad("no certificate in the file".into()))?
            .map_err(|e| bad(e.to_string()))?;
        Ok(Transport::Tls(first))
    }
}

/// The address to probe for a listen address: an unspecified one (0.0.0.0, ::) becomes the
/// loopback address of its family.
pub fn probe_addr(listen: SocketAddr) -> SocketAddr {
    let mut a = listen;
    if a.ip().is_unspecified() {
        a.set_ip(match a {
            SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
            SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
        });
    }
    a
}

/// GETs `path` from `host_port` over `transport`; Ok only on 200.
pub fn check(
    host_port: &str,
    path: &str,
    timeout: Duration,
    transport: &Transport,
) -> Result<(), HealthError> {
    let addr = host_port
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| HealthError::Resolve(host_port.to_string()))?;
    let addr = probe_addr(addr);
    let connect = |source| HealthError::Connect { addr, source };
    let s = TcpStream::connect_timeout(&addr, timeout).map_err(connect)?;
    s.set_read_timeout(Some(timeout)).map_err(connect)?;
    s.set_write_timeout(Some(timeout)).map_err(connect)?;
    let status = match transport {
        Transport::Plain => status_of(s, addr, path).map_err(connect)?,
        Transport::Tls(cert) => {
            let tls = rustls::ClientConnection::new(pinned_client(cert)?, addr.ip().into())?;
            status_of(rustls::StreamOwned::new(tls, s), addr, path).map_err(connect)?
        }
    };
    if status == "200" {
        Ok(())
    } else {
        Err(HealthError::Status {
            path: path.to_string(),
            status,
        })
    }
}

/// Sends the GET on `s` and returns the status line's code ("nothing" without one).
fn status_of(mut s: impl Read + Write, addr: SocketAddr, path: &str) -> std::io::Result<String> {
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes())?;
    s.flush()?;
    let mut head = [0u8; 64];
    let mut n = 0;
    while n < head.len() {
        match s.read(&mut head[n..])? {
            0 => break,
            k => n += k,
        }
        if head[..n].contains(&b'\n') {
            break;
        }
    }
    let line = String::from_utf8_lossy(&head[..n]);
    Ok(line
        .split_whitespace()
        .nth(1)
        .unwrap_or("nothing")
        .to_string())
}

/// A TLS client that trusts `cert` alone, whatever name it carries.
fn pinned_client(cert: &CertificateDer<'static>) -> Result<Arc<rustls::ClientConfig>, HealthError> {
    let provider = Arc::new(crypto_provider());
    let verifier = Pinned {
        cert: cert.clone(),
        algorithms: provider.signature_verification_algorithms,
    };
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .dangerous()
        .with_custom_certificate_verifier(Arc::new(verifier))
        .with_no_client_auth();
    Ok(Arc::new(config))
}

/// Accepts the one pinned certificate; the handshake's signatures are checked as usual.
#[derive(Debug)]
struct Pinned {
    cert: CertificateDer<'static>,
    algorithms: WebPkiSupportedAlgorithms,
}

impl ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        if end_entity.as_ref() == self.cert.as_ref() {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::General(
                "the peer's certificate is not the one in server.tls_cert_file".into(),
            ))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.algorithms.supported_schemes()
    }
}
