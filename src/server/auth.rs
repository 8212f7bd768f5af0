//! Who a request speaks for: static bearer tokens from `[server]` config (compared in constant
//! time with `subtle` against every configured token, never logged or echoed), and per-vehicle
//! JWTs signed by the fleet operator (EdDSA / Ed25519), verified offline against
//! `server.vehicle_jwt_public_key_file`.
//!
//! With no `vehicle_tokens` and no JWT key configured the vehicle endpoints are open (the
//! loopback default); admin actions then need no token either unless an `admin_token` is set,
//! and then only that token (401 without it); callers without it act as fleet vehicles.
//! With vehicle credentials but no admin token, admin actions are refused (403): nobody can be
//! an operator.
//!
//! A static vehicle token speaks for the whole fleet (development and tests). A JWT speaks for
//! one vehicle: its `sub`. Where the vehicle id is known, [`Credential::may_report_for`] refuses
//! any other id (403 `wrong_vehicle`) and a token that expired since it was checked (401).

use super::problem::Rejection;
use crate::config::{Secret, ServerConfig};
use crate::table::Holder;
use axum::http::{header, HeaderMap, StatusCode};
use jsonwebtoken::{errors::ErrorKind, Algorithm, DecodingKey, Validation};
use serde::Deserialize;
use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};
use subtle::ConstantTimeEq;

/// Who a request speaks for, as the handlers that only need the kind see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Caller {
    /// No credentials are configured: everyone is allowed.
    Open,
    Vehicle,
    Admin,
}

/// A checked credential.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Credential {
    /// No credentials are configured: everyone may report for any vehicle.
    Open,
    /// A static vehicle token: the whole fleet.
    Fleet,
    /// A vehicle JWT: only vehicle `id`, until `exp` (seconds since the epoch).
    Vehicle { id: String, exp: u64 },
    /// The admin token.
    Admin,
}

impl Credential {
    /// Who holds what this credential, connected from `peer`, reports
    /// (`server.max_vehicles_per_peer`): a vehicle JWT holds its own `sub`; any other caller
    /// (no credentials configured, a fleet token, the admin token) its peer address.
    pub fn holder(&self, peer: Option<IpAddr>) -> Holder {
        match self {
            Credential::Vehicle { id, .. } => Holder::Credential(id.clone()),
            Credential::Open | Credential::Fleet | Credential::Admin => Holder::Peer(peer),
        }
    }

    pub fn caller(&self) -> Caller {
        match self {
            Credential::Open => Caller::Open,
            Credential::Fleet | Credential::Vehicle { .. } => Caller::Vehicle,
            Credential::Admin => Caller::Admin,
        }
    }

    /// Whether this credential may report (or leave) as vehicle `id`: a JWT only for its `sub`
    /// (403 `wrong_vehicle` otherwise), and only until its `exp` (401 after it).
    pub fn may_report_for(&self, id: &str) -> Result<(), Rejection> {
        match self {
            Credential::Open | Credential::Fleet | Credential::Admin => Ok(()),
            Credential::Vehicle { id: sub, exp } => {
                if now_s() > *exp {
                    return Err(expired());
                }
                if sub != id {
                    return Err(Rejection::new(
                        StatusCode::FORBIDDEN,
                        "wrong_vehicle",
                        format!("this token may report only for vehicle {sub}"),
                    )
                    .with_field("vehicle_id"));
                }
                Ok(())
            }
        }
    }
}

/// How long this credential is still good for: a JWT until its `exp` has passed (the first
/// whole second after it), anything else for good (None).
pub fn valid_for(credential: &Credential) -> Option<std::time::Duration> {
    let Credential::Vehicle { exp, .. } = credential else {
        return None;
    };
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    let end = std::time::Duration::from_secs(exp.saturating_add(1));
    Some(end.saturating_sub(now))
}

/// The refusal of a vehicle token past its `exp`.
pub fn expired() -> Rejection {
    Rejection::new(
        StatusCode::UNAUTHORIZED,
        "unauthorized",
        "the vehicle token has expired",
    )
}

fn now_s() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Why the JWT key could not be used (at start).
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("server.vehicle_jwt_public_key_file {path}: {source}")]
    KeyFile {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "server.vehicle_jwt_public_key_file {path}: not an Ed25519 public key in PEM: {reason}"
    )]
    Key { path: String, reason: String },
}

/// The claims a vehicle JWT must carry.
#[derive(Debug, Deserialize)]
struct Claims {
    sub: String,
    exp: u64,
}

struct Verifier {
    key: DecodingKey,
    validation: Validation,
}

type VerifierCache = Mutex<HashMap<(String, String, u32), Arc<Verifier>>>;

/// The verifier for the configured key file, read once per process and key file.
fn verifier(cfg: &ServerConfig) -> Result<Option<Arc<Verifier>>, AuthError> {
    if cfg.vehicle_jwt_public_key_file.is_empty() {
        return Ok(None);
    }
    static CACHE: OnceLock<VerifierCache> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    let k = (
        cfg.vehicle_jwt_public_key_file.clone(),
        cfg.vehicle_jwt_audience.clone(),
        cfg.clock_skew_tolerance_ms,
    );
    if let Some(v) = cache.lock().unwrap_or_else(|e| e.into_inner()).get(&k) {
        return Ok(Some(v.clone()));
    }
    let path = &cfg.vehicle_jwt_public_key_file;
    let pem = std::fs::read(path).map_err(|source| AuthError::KeyFile {
        path: path.clone(),
        source,
    })?;
    let key = DecodingKey::from_ed_pem(&pem).map_err(|e| AuthError::Key {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let mut validation = Validation::new(Algorithm::EdDSA);
    validation.set_required_spec_claims(&["exp", "sub"]);
    validation.leeway = u64::from(cfg.clock_skew_tolerance_ms).div_ceil(1000);
    if cfg.vehicle_jwt_audience.is_empty() {
        validation.validate_aud = false;
    } else {
        validation.set_audience(&[&cfg.vehicle_jwt_audience]);
    }
    let v = Arc::new(Verifier { key, validation });
    cache
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(k, v.clone());
    Ok(Some(v))
}

/// Reads and checks the JWT key, so a bad file stops the server at start, not at the first
/// vehicle.
pub fn load(cfg: &ServerConfig) -> Result<(), AuthError> {
    verifier(cfg).map(|_| ())
}

/// Whether any vehicle credential (static token or JWT key) is configured.
pub fn vehicles_authenticate(cfg: &ServerConfig) -> bool {
    !cfg.vehicle_tokens.is_empty() || !cfg.vehicle_jwt_public_key_file.is_empty()
}

/// The token of an `Authorization: Bearer <token>` header (the scheme in any case, RFC 9110
/// §11.1).
fn bearer(headers: &HeaderMap) -> Option<&[u8]> {
    let v = headers.get(header::AUTHORIZATION)?.as_bytes();
    let (scheme, rest) = v.split_at_checked(7)?;
    scheme
        .eq_ignore_ascii_case(b"Bearer ")
        .then(|| rest.trim_ascii())
}

fn matches(token: &[u8], secret: &Secret) -> bool {
    !secret.is_empty() && bool::from(token.ct_eq(secret.expose().as_bytes()))
}

/// Checks the bearer token; a missing, wrong, expired or badly signed one is 401 when
/// credentials are configured.
pub fn credential(cfg: &ServerConfig, headers: &HeaderMap) -> Result<Credential, Rejection> {
    if !vehicles_authenticate(cfg) {
        if cfg.admin_token.is_empty() {
            return Ok(Credential::Open);
        }
        // The vehicle endpoints are open; the admin token alone marks the operator, and
        // everyone else may act as any vehicle of the fleet (never as the operator).
        let admin = bearer(headers).is_some_and(|t| matches(t, &cfg.admin_token));
        return Ok(if admin {
            Credential::Admin
        } else {
            Credential::Fleet
        });
    }
    let Some(token) = bearer(headers) else {
        return Err(Rejection::unauthorized());
    };
    let admin = matches(token, &cfg.admin_token);
    // Every token is compared, whichever matches, so timing does not tell which one did.
    let fleet = cfg
        .vehicle_tokens
        .iter()
        .fold(false, |any, t| any | matches(token, t));
    if admin {
        return Ok(Credential::Admin);
    }
    if fleet {
        return Ok(Credential::Fleet);
    }
    let verifier = match verifier(cfg) {
        Ok(Some(v)) => v,
        Ok(None) => return Err(Rejection::unauthorized()),
        Err(e) => {
            // `load` ran at start, so only a file changed since then gets here.
            tracing::error!(error = %e, "vehicle JWT key unusable");
            return Err(Rejection::unauthorized());
        }
    };
    let Ok(text) = std::str::from_utf8(token) else {
        return Err(Rejection::unauthorized());
    };
    match jsonwebtoken::decode::<Claims>(text, &verifier.key, &verifier.validation) {
        Ok(data) => Ok(Credential::Vehicle {
            id: data.claims.sub,
            exp: data.claims.exp,
        }),
        Err(e) => Err(Rejection::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            match e.kind() {
                ErrorKind::ExpiredSignature => "the vehicle token has expired",
                ErrorKind::InvalidAudience => "the vehicle token is for another audience",
                _ => "a valid bearer token is required (Authorization: Bearer <token>)",
            },
        )),
    }
}

/// Identifies the caller; a missing or wrong token is 401 when credentials are configured.
pub fn caller(cfg: &ServerConfig, headers: &HeaderMap) -> Result<Caller, Rejection> {
    credential(cfg, headers).map(|c| c.caller())
}

/// A vehicle (or the operator) may report and read.
pub fn vehicle(cfg: &ServerConfig, headers: &HeaderMap) -> Result<Caller, Rejection> {
    caller(cfg, headers)
}

/// Only the operator may change the mode or remove any vehicle.
pub fn admin(cfg: &ServerConfig, headers: &HeaderMap) -> Result<(), Rejection> {
    match caller(cfg, headers)? {
        Caller::Open | Caller::Admin => Ok(()),
        // With open vehicle endpoints the admin token is the only credential: its absence
        // is a missing credential.
        Caller::Vehicle if !vehicles_authenticate(cfg) => Err(Rejection::unauthorized()),
        Caller::Vehicle => Err(Rejection::forbidden(if cfg.admin_token.is_empty() {
            "operator actions are disabled: no server.admin_token is configured"
        } else {
            "this action needs the admin token"
        })),
    }
}

/// Whether a listen address may be used with this configuration: a non-loopback address needs
/// TLS, vehicle authentication (tokens or a JWT key) and an admin token, unless `insecure`.
pub fn check_exposure(cfg: &ServerConfig, insecure: bool) -> Result<(), String> {
    let addr = cfg.listen_addr().map_err(|e| e.to_string())?;
    if addr.ip().is_loopback() || insecure {
        return Ok(());
    }
    let mut missing = Vec::new();
    if !cfg.tls() {
        missing.push("TLS (server.tls_cert_file, server.tls_key_file)");
    }
    if !vehicles_authenticate(cfg) {
        missing.push(
            "vehicle authentication (server.vehicle_jwt_public_key_file or server.vehicle_tokens)",
        );
    }
    if cfg.admin_token.is_empty() {
        missing.push("server.admin_token");
    }
    if !missing.is_empty() {
        return Err(format!(
            "refusing to listen on non-loopback address {addr} without {} (set them, e.g. \
             RSU_SERVER_TLS_CERT_FILE, RSU_SERVER_TLS_KEY_FILE, RSU_SERVER_VEHICLE_TOKENS and \
             RSU_SERVER_ADMIN_TOKEN, or pass --insecure)",
            missing.join(", ")
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::bearer;
    use axum::http::{header, HeaderMap, HeaderValue};

    #[test]
    fn the_bearer_scheme_is_read_in_any_case() {
        let mut checked = 0;
        for (value, token) in [
            ("Bearer abc", Some("abc")),
            ("bearer abc ", Some("abc")),
            ("BEARER abc", Some("abc")),
            ("Basic abc", None),
            ("Bearer", None),
            ("Bearerabc", None),
        ] {
            let mut h = HeaderMap::new();
            h.insert(header::AUTHORIZATION, HeaderValue::from_static(value));
            assert_eq!(bearer(&h), token.map(str::as_bytes), "{value:?}");
            checked += 1;
        }
        assert_eq!(checked, 6);
    }
}
