//! The review UI: one self-contained HTML page (`web/ui/index.html`: status, trigger, live
//! events, capture browser with images, files, report and delete) served at `/`. It is a static
//! shell with no data in it, so it is public like the login: everything it shows comes from the
//! JSON API, which enforces the session and role rules; on a 401 the page shows its login form.

use axum::http::header;
use axum::response::IntoResponse;

/// The page, compiled in so the daemon has no asset folder to find.
pub(crate) const INDEX_HTML: &str = include_str!("../ui/index.html");

/// The review UI.
#[utoipa::path(get, path = "/", tag = "ops",
    responses((status = 200, description = "The review UI (a static HTML page that uses this API)",
        content_type = "text/html")))]
pub(crate) async fn index() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; script-src 'self' 'unsafe-inline'; \
                 style-src 'self' 'unsafe-inline'; img-src 'self'; frame-ancestors 'none'",
            ),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        INDEX_HTML,
    )
}

#[cfg(test)]
mod tests {
    use super::INDEX_HTML;

    /// The API paths the page calls, as literal prefixes (`/api/v1/captures/` before a
    /// `${id}` template stands for `/api/v1/captures/{id}`).
    fn called_paths() -> Vec<String> {
        let mut paths: Vec<String> = INDEX_HTML
            .match_indices("/api/v1/")
            .map(|(at, _)| {
                INDEX_HTML[at..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || "/._-".contains(*c))
                    .collect()
            })
            .collect();
        paths.sort();
        paths.dedup();
        paths
    }

    /// True if `called` (a literal prefix, possibly ending in `/` before a parameter) names
    /// the documented `route`.
    fn names_route(called: &str, route: &str) -> bool {
        let called: Vec<&str> = called.split('/').collect();
        let route: Vec<&str> = route.split('/').collect();
        called.len() == route.len()
            && called
                .iter()
                .zip(&route)
                .all(|(c, r)| c == r || (r.starts_with('{') && c.is_empty()))
    }

    #[test]
    fn every_api_call_of_the_page_is_a_documented_route() {
        let doc = crate::openapi();
        let routes: Vec<&String> = doc.paths.paths.keys().collect();
        let called = called_paths();
        assert!(called.len() >= 6, "{called:?}");
        for path in &called {
            assert!(
                routes.iter().any(|r| names_route(path, r)),
                "the UI calls {path}, which the API does not document: {routes:?}"
            );
        }
        // The page loads nothing from elsewhere (an offline booth has no CDN).
        for needle in ["http://", "https://", "//cdn", "<link "] {
            assert!(!INDEX_HTML.contains(needle), "{needle}");
        }
    }
}
