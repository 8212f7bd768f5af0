//! `rsu healthcheck`: asks a running daemon's `/healthz` (or `/readyz`) and exits 0 only on
//! 200. Plain blocking HTTP/1.1 over `std::net` with timeouts, so a container `HEALTHCHECK` can
//! run the binary itself without curl in the image.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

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

/// GETs `path` from `host_port` and returns the status line's code on 200.
pub fn check(host_port: &str, path: &str, timeout: Duration) -> Result<(), HealthError> {
    let addr = host_port
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| HealthError::Resolve(host_port.to_string()))?;
    let addr = probe_addr(addr);
    let connect = |source| HealthError::Connect { addr, source };
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(connect)?;
    s.set_read_timeout(Some(timeout)).map_err(connect)?;
    s.set_write_timeout(Some(timeout)).map_err(connect)?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).map_err(connect)?;
    let mut head = [0u8; 64];
    let mut n = 0;
    while n < head.len() {
        match s.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) => return Err(connect(e)),
        }
        if head[..n].contains(&b'\n') {
            break;
        }
    }
    let line = String::from_utf8_lossy(&head[..n]);
    let status = line
        .split_whitespace()
        .nth(1)
        .unwrap_or("nothing")
        .to_string();
    if status == "200" {
        Ok(())
    } else {
        Err(HealthError::Status {
            path: path.to_string(),
            status,
        })
    }
}
