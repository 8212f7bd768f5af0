//! Why a request or message was refused: one [`Rejection`] type shared by HTTP and WebSocket,
//! rendered as RFC 9457 `application/problem+json` (HTTP) or as an `error` message (WS).
//!
//! Every rejection has a stable machine-readable `code` (also the last part of the problem's
//! `type` URI), a status, a human `detail` and, where one field is at fault, its name. Nothing
//! internal (no stack trace, no token) ever appears in a rejection.

use crate::table::{Refusal, RefusalKind};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// The prefix of every problem `type`.
pub const PROBLEM_TYPE_PREFIX: &str = "urn:intersection-manager:problem:";

/// The code of a refusal, left on its HTTP response for the refusal counter
/// (`rsu_http_refusals_total`, `server::app::count_refusal`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProblemCode(pub &'static str);

/// A refused request or message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{code}: {detail}")]
pub struct Rejection {
    pub status: StatusCode,
    /// Stable code, e.g. `invalid_field`, `stale_seq`.
    pub code: &'static str,
    pub detail: String,
    /// The field at fault, when one is.
    pub field: Option<String>,
}

impl Rejection {
    pub fn new(status: StatusCode, code: &'static str, detail: impl Into<String>) -> Rejection {
        Rejection {
            status,
            code,
            detail: detail.into(),
            field: None,
        }
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Rejection {
        self.field = Some(field.into());
        self
    }

    pub fn malformed(detail: impl Into<String>) -> Rejection {
        Rejection::new(StatusCode::BAD_REQUEST, "malformed_json", detail)
    }

    /// A field that is missing, of the wrong type, unknown or out of range.
    pub fn field(field: &str, detail: impl Into<String>) -> Rejection {
        Rejection::new(StatusCode::BAD_REQUEST, "invalid_field", detail).with_field(field)
    }

    pub fn unauthorized() -> Rejection {
        Rejection::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "a valid bearer token is required (Authorization: Bearer <token>)",
        )
    }

    pub fn forbidden(detail: impl Into<String>) -> Rejection {
        Rejection::new(StatusCode::FORBIDDEN, "forbidden", detail)
    }

    pub fn not_found(detail: impl Into<String>) -> Rejection {
        Rejection::new(StatusCode::NOT_FOUND, "not_found", detail)
    }

    fn title(&self) -> &'static str {
        self.status.canonical_reason().unwrap_or("Error")
    }

    /// The RFC 9457 body.
    pub fn problem(&self) -> Problem<'_> {
        Problem {
            type_: format!("{PROBLEM_TYPE_PREFIX}{}", self.code),
            title: self.title(),
            status: self.status.as_u16(),
            detail: &self.detail,
            code: self.code,
            field: self.field.as_deref(),
        }
    }
}

/// The status of each kind of refusal by the vehicle table: the report is unacceptable (422),
/// a limit is reached (429), or it conflicts with the table (409).
impl From<Refusal> for Rejection {
    fn from(r: Refusal) -> Rejection {
        let status = match r.kind() {
            RefusalKind::Unacceptable => StatusCode::UNPROCESSABLE_ENTITY,
            RefusalKind::Limit => StatusCode::TOO_MANY_REQUESTS,
            RefusalKind::Conflict => StatusCode::CONFLICT,
        };
        let rejection = Rejection::new(status, r.code(), r.to_string());
        match r.field() {
            Some(f) => rejection.with_field(f),
            None => rejection,
        }
    }
}

/// `application/problem+json` (RFC 9457) with the `code` and `field` extension members.
#[derive(Debug, Serialize)]
pub struct Problem<'a> {
    #[serde(rename = "type")]
    pub type_: String,
    pub title: &'static str,
    pub status: u16,
    pub detail: &'a str,
    pub code: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<&'a str>,
}

impl IntoResponse for Rejection {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.problem()).unwrap_or_default();
        let mut r = (self.status, body).into_response();
        r.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        if self.status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        r.extensions_mut().insert(ProblemCode(self.code));
        if self.status == StatusCode::REQUEST_TIMEOUT {
            // The rest of a body that did not come in time is not waited for.
            r.headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
        }
        r
    }
}
