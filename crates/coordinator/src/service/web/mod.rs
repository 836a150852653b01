//! `coordinator --http ADDR`: the live view. One page (its HTML, script and style compiled
//! into the binary; no CDN) showing jobs and workers, and the current frame filling in as
//! units merge: the merged sums divided by the samples so far, with each tile outlined in
//! the colour of the worker whose result was merged into it last. Updates arrive over
//! server-sent events.
//!
//! Access is the gRPC API's: when the farm has tokens, every `/api` request needs a client
//! token as `Authorization: Bearer` (the page asks for it once and keeps it for the tab);
//! the address must pass the same exposure rule; with TLS configured the view is served
//! over TLS with the farm's certificate (and client CA).
//!
//! - `GET /`, `/app.js`, `/style.css`: the page.
//! - `GET /api/farm`: jobs and workers as JSON.
//! - `GET /api/events`: the same JSON as an event each time it changes (`text/event-stream`).
//! - `GET /api/jobs/{id}/frames/{n}/preview`: the frame so far as a PNG.
//! - `GET /api/jobs/{id}/frames/{n}/tiles`: who traced each tile, as JSON.
//!
//! `snapshot` shapes what the view shows from the state; `http1` serves its connections.

mod snapshot;

use super::auth::Tokens;
use super::Farm;
use crate::CoordinatorError;
use axum::body::Body;
use axum::extract::{Path, State as Extract};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Semaphore;

const INDEX: &str = include_str!("index.html");
const SCRIPT: &str = include_str!("app.js");
const STYLE: &str = include_str!("style.css");

/// Event streams open at once, pictures made at once, connections at once.
const STREAMS: usize = 16;
const PICTURES: usize = 2;
const CONNECTIONS: usize = 64;
/// Written frames whose pictures are kept for the view (the most recent).
const RECENT: usize = 4;

/// A written frame's picture, kept for the view once its film is gone.
pub struct Recent {
    pub job: u64,
    pub frame: u32,
    pub png: Arc<Vec<u8>>,
}

/// Pictures of the last few written frames.
#[derive(Default)]
pub struct RecentFrames(std::sync::Mutex<VecDeque<Recent>>);

impl RecentFrames {
    pub fn keep(&self, r: Recent) {
        let mut q = self.0.lock().unwrap_or_else(|e| e.into_inner());
        q.retain(|o| (o.job, o.frame) != (r.job, r.frame));
        q.push_back(r);
        while q.len() > RECENT {
            q.pop_front();
        }
    }
    fn get(&self, job: u64, frame: u32) -> Option<Arc<Vec<u8>>> {
        let q = self.0.lock().unwrap_or_else(|e| e.into_inner());
        q.iter()
            .find(|r| (r.job, r.frame) == (job, frame))
            .map(|r| r.png.clone())
    }
}

#[derive(Clone)]
struct View {
    farm: Farm,
    tokens: Option<Arc<Tokens>>,
    streams: Arc<Semaphore>,
    pictures: Arc<Semaphore>,
    /// The last picture of a frame being merged, and when it was made: viewers polling
    /// the same frame share one picture a [`PICTURE_AGE`].
    last_picture: Arc<std::sync::Mutex<Option<Picture>>>,
}

/// A frame's picture: (job, frame, when made, the PNG).
type Picture = (u64, u32, std::time::Instant, Arc<Vec<u8>>);

/// How long a frame's picture is served again before it is made anew.
const PICTURE_AGE: Duration = Duration::from_millis(1000);

fn text(code: StatusCode, msg: impl Into<String>) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        msg.into(),
    )
        .into_response()
}

fn asset(kind: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(kind)),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        body,
    )
        .into_response()
}

impl View {
    /// `Some(refusal)` when the request may not see the farm.
    fn refuse(&self, h: &HeaderMap) -> Option<Response> {
        let tokens = self.tokens.as_ref()?;
        let auth = h.get(header::AUTHORIZATION).map(|v| v.as_bytes());
        if tokens.allows_client(auth) {
            return None;
        }
        Some(
            (
                StatusCode::UNAUTHORIZED,
                [(header::WWW_AUTHENTICATE, "Bearer")],
                "this farm needs a client token (--client-token-file) as `Authorization: Bearer TOKEN`\n",
            )
                .into_response(),
        )
    }

    fn cached(&self, job: u64, frame: u32) -> Option<Arc<Vec<u8>>> {
        let c = self.last_picture.lock().unwrap_or_else(|e| e.into_inner());
        c.as_ref()
            .filter(|(j, f, at, _)| (*j, *f) == (job, frame) && at.elapsed() < PICTURE_AGE)
            .map(|(.., png)| png.clone())
    }

    fn cache(&self, job: u64, frame: u32, png: Arc<Vec<u8>>) {
        let mut c = self.last_picture.lock().unwrap_or_else(|e| e.into_inner());
        *c = Some((job, frame, std::time::Instant::now(), png));
    }

    fn farm_json(&self) -> String {
        let now = self.farm.now();
        let st = self.farm.state();
        snapshot::farm_json(&st, now, &self.farm.config.build_id).to_string()
    }
}

async fn farm(Extract(v): Extract<View>, h: HeaderMap) -> Response {
    if let Some(r) = v.refuse(&h) {
        return r;
    }
    ([(header::CONTENT_TYPE, "application/json")], v.farm_json()).into_response()
}

async fn events(Extract(v): Extract<View>, h: HeaderMap) -> Response {
    if let Some(r) = v.refuse(&h) {
        return r;
    }
    let Ok(permit) = v.streams.clone().try_acquire_owned() else {
        return text(
            StatusCode::SERVICE_UNAVAILABLE,
            "too many views open; try again later\n",
        );
    };
    let mut stopping = v.farm.stopping.clone();
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<String, std::convert::Infallible>>(2);
    tokio::spawn(async move {
        let _permit = permit;
        let mut iv = tokio::time::interval(Duration::from_millis(250));
        let (mut last, mut quiet) = (String::new(), 0u32);
        loop {
            tokio::select! {
                _ = iv.tick() => {}
                _ = stopping.changed() => break,
            }
            let now = v.farm_json();
            let msg = if now != last {
                quiet = 0;
                let m = format!("event: farm\ndata: {now}\n\n");
                last = now;
                m
            } else {
                quiet += 1;
                if quiet % 60 != 0 {
                    continue;
                }
                ": still here\n\n".to_string()
            };
            if tx.send(Ok(msg)).await.is_err() {
                break;
            }
        }
    });
    let body = Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
    (
        [
            (header::CONTENT_TYPE, "text/event-stream"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

async fn preview(
    Extract(v): Extract<View>,
    h: HeaderMap,
    Path((job, frame)): Path<(u64, u32)>,
) -> Response {
    if let Some(r) = v.refuse(&h) {
        return r;
    }
    let Ok(_permit) = v.pictures.acquire().await else {
        return text(StatusCode::SERVICE_UNAVAILABLE, "stopping\n");
    };
    if let Some(png) = v.cached(job, frame) {
        return png_response(png);
    }
    let farm = v.farm.clone();
    // Read band by band (never the whole film under the lock), tone-mapped after.
    let made = tokio::task::spawn_blocking(move || {
        let mut p = snapshot::partial_shape(&farm.state(), job, frame)?;
        let n = p.width as usize * p.height as usize;
        for start in (0..n).step_by(snapshot::BAND_PIXELS) {
            if !snapshot::partial_band(&farm.state(), job, frame, start, &mut p) {
                return None;
            }
        }
        let bytes = rackfocus_core::output::to_srgb8(&p.rgb, p.exposure, p.tonemap);
        Some(rackfocus_core::output::png_rgb8(p.width, p.height, &bytes))
    })
    .await;
    let png = match made {
        Ok(Some(Ok(png))) => {
            let png = Arc::new(png);
            v.cache(job, frame, png.clone());
            png
        }
        Ok(Some(Err(e))) => return text(StatusCode::INTERNAL_SERVER_ERROR, e),
        Err(e) => return text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        Ok(None) => match v.farm.recent.get(job, frame) {
            Some(png) => png,
            None => {
                return text(
                    StatusCode::NOT_FOUND,
                    format!("job {job} frame {frame} is neither being merged nor just written\n"),
                )
            }
        },
    };
    png_response(png)
}

fn png_response(png: Arc<Vec<u8>>) -> Response {
    (
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        png.as_ref().clone(),
    )
        .into_response()
}

async fn tiles(
    Extract(v): Extract<View>,
    h: HeaderMap,
    Path((job, frame)): Path<(u64, u32)>,
) -> Response {
    if let Some(r) = v.refuse(&h) {
        return r;
    }
    let json = snapshot::tiles_json(&v.farm.state(), job, frame);
    match json {
        Some(j) => ([(header::CONTENT_TYPE, "application/json")], j.to_string()).into_response(),
        None => text(
            StatusCode::NOT_FOUND,
            format!("job {job} frame {frame} is not being merged\n"),
        ),
    }
}

impl Farm {
    /// Serves the live view on `listener` until the farm stops (see the module docs).
    pub async fn serve_web(
        &self,
        listener: tokio::net::TcpListener,
    ) -> Result<(), CoordinatorError> {
        let addr = listener.local_addr().map_err(|e| {
            CoordinatorError::Tls(format!("the view's listener has no address: {e}"))
        })?;
        self.config.check_exposure(addr)?;
        let acceptor = match &self.config.tls {
            Some(t) => Some(super::tls::acceptor(t, b"http/1.1", "the live view's TLS")?),
            None => None,
        };
        self.web_on
            .store(true, std::sync::atomic::Ordering::Relaxed);
        let view = View {
            farm: self.clone(),
            tokens: self.config.tokens.clone().map(Arc::new),
            streams: Arc::new(Semaphore::new(STREAMS)),
            pictures: Arc::new(Semaphore::new(PICTURES)),
            last_picture: Default::default(),
        };
        let app = axum::Router::new()
            .route(
                "/",
                axum::routing::get(|| async { asset("text/html; charset=utf-8", INDEX) }),
            )
            .route(
                "/app.js",
                axum::routing::get(|| async { asset("text/javascript; charset=utf-8", SCRIPT) }),
            )
            .route(
                "/style.css",
                axum::routing::get(|| async { asset("text/css; charset=utf-8", STYLE) }),
            )
            .route("/api/farm", axum::routing::get(farm))
            .route("/api/events", axum::routing::get(events))
            .route(
                "/api/jobs/{job}/frames/{frame}/preview",
                axum::routing::get(preview),
            )
            .route(
                "/api/jobs/{job}/frames/{frame}/tiles",
                axum::routing::get(tiles),
            )
            .with_state(view);
        // Its own byte counters: the farm's count gRPC connections only.
        let metrics = Arc::new(crate::metrics::ServiceMetrics::default());
        let stopping = self.stopping.clone();
        http1::serve(listener, acceptor, app, stopping, CONNECTIONS, metrics).await;
        Ok(())
    }
}

mod http1;
