//! The viewer's page: three files embedded in the binary (no build step, nothing loaded from elsewhere).

use axum::http::header;
use axum::response::{IntoResponse, Response};

const INDEX_HTML: &str = include_str!("page/index.html");
const APP_JS: &str = include_str!("page/app.js");
const STYLE_CSS: &str = include_str!("page/style.css");

fn text(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

pub(super) fn html() -> Response {
    text("text/html; charset=utf-8", INDEX_HTML)
}

pub(super) fn js() -> Response {
    text("text/javascript; charset=utf-8", APP_JS)
}

pub(super) fn css() -> Response {
    text("text/css; charset=utf-8", STYLE_CSS)
}
