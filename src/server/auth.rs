//! Bearer-token checks. Tokens come from `[server]` config, are compared in constant time
//! (`subtle`) against every configured token, and are never logged or echoed.
//!
//! With no `vehicle_tokens` configured the vehicle endpoints are open (the loopback default);
//! admin actions then need no token either unless an `admin_token` is set. With vehicle tokens
//! but no admin token, admin actions are refused (403): nobody can be an operator.

use super::problem::Rejection;
use crate::config::{Secret, ServerConfig};
use axum::http::{header, HeaderMap};
use subtle::ConstantTimeEq;

/// Who a request speaks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Caller {
    /// No tokens are configured: everyone is allowed.
    Open,
    Vehicle,
    Admin,
}

fn bearer(headers: &HeaderMap) -> Option<&[u8]> {
    let v = headers.get(header::AUTHORIZATION)?.as_bytes();
    let rest = v
        .strip_prefix(b"Bearer ")
        .or_else(|| v.strip_prefix(b"bearer "))?;
    Some(rest.trim_ascii())
}

fn matches(token: &[u8], secret: &Secret) -> bool {
    !secret.is_empty() && bool::from(token.ct_eq(secret.expose().as_bytes()))
}

/// Identifies the caller; a missing or wrong token is 401 when tokens are configured.
pub fn caller(cfg: &ServerConfig, headers: &HeaderMap) -> Result<Caller, Rejection> {
    if cfg.vehicle_tokens.is_empty() && cfg.admin_token.is_empty() {
        return Ok(Caller::Open);
    }
    let Some(token) = bearer(headers) else {
        return Err(Rejection::unauthorized());
    };
    let admin = matches(token, &cfg.admin_token);
    // Every token is compared, whichever matches, so timing does not tell which one did.
    let vehicle = cfg
        .vehicle_tokens
        .iter()
        .fold(false, |any, t| any | matches(token, t));
    if admin {
        Ok(Caller::Admin)
    } else if vehicle {
        Ok(Caller::Vehicle)
    } else {
        Err(Rejection::unauthorized())
    }
}

/// A vehicle (or the operator) may report and read.
pub fn vehicle(cfg: &ServerConfig, headers: &HeaderMap) -> Result<Caller, Rejection> {
    caller(cfg, headers)
}

/// Only the operator may change the mode or remove any vehicle.
pub fn admin(cfg: &ServerConfig, headers: &HeaderMap) -> Result<(), Rejection> {
    match caller(cfg, headers)? {
        Caller::Open | Caller::Admin => Ok(()),
        Caller::Vehicle => Err(Rejection::forbidden(if cfg.admin_token.is_empty() {
            "operator actions are disabled: no server.admin_token is configured"
        } else {
            "this action needs the admin token"
        })),
    }
}

/// Whether a listen address may be used with this configuration: a non-loopback address needs
/// both vehicle tokens and an admin token, unless `insecure` is given.
pub fn check_exposure(cfg: &ServerConfig, insecure: bool) -> Result<(), String> {
    let addr = cfg.listen_addr().map_err(|e| e.to_string())?;
    if addr.ip().is_loopback() || insecure {
        return Ok(());
    }
    if cfg.vehicle_tokens.is_empty() || cfg.admin_token.is_empty() {
        return Err(format!(
            "refusing to listen on non-loopback address {addr} without server.vehicle_tokens and \
             server.admin_token (set them, e.g. RSU_SERVER_VEHICLE_TOKENS and \
             RSU_SERVER_ADMIN_TOKEN, or pass --insecure)"
        ));
    }
    Ok(())
}
