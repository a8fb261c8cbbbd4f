//! The station's web server: a small HTTP/1.1 server on tokio (one request per connection) with
//! the page, the API and the live WebSocket.
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page (`page.html`, embedded) |
//! | `GET /api/state` | the state as JSON ([`crate::state::State::to_json`]) |
//! | `POST /api/sketch` | a sketch becomes the next `sketch/query` → `{"query_id": N}` |
//! | `GET /api/frame.jpg` | the newest view as JPEG, grasps drawn in |
//! | `GET /api/live` | WebSocket: a text message with the state after every change, and a binary JPEG after it whenever the view's frame changed |
//!
//! Every route needs the run's token (`?token=`, `X-Station-Token` or `Authorization: Bearer`),
//! compared in constant time. A request with an `Origin` header must come from this very origin
//! (`http://` + its `Host`), so a page from another site can neither read the state nor inject a
//! sketch. Bodies over [`MAX_BODY`] get 413. The live feed only ever sends the newest state: a
//! slow client skips versions, and one that stops reading is dropped after [`SEND_TIMEOUT`]; the
//! graph's loop never waits on a client.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use sketchgrasp_ipc_types::SketchQuery;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{oneshot, watch};
use tokio_tungstenite::tungstenite::protocol::Role;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::WebSocketStream;

use crate::state::{State, View};

/// Largest request body accepted (a sketch is a few kB).
pub const MAX_BODY: usize = 1 << 20;
/// Largest request head (request line and headers).
const MAX_HEAD: usize = 16 << 10;
/// Connections served at once; more get 503.
const MAX_CONNECTIONS: usize = 64;
/// Live WebSocket clients at once; more get 503.
const MAX_LIVE: usize = 16;
/// A request must arrive within this.
const READ_TIMEOUT: Duration = Duration::from_secs(10);
/// A live client that does not take a message within this is dropped.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(5);

const PAGE: &str = include_str!("page.html");

/// A sketch for the publisher thread, with where to say whether it went out.
pub struct Submit {
    pub query: Box<SketchQuery>,
    pub strokes: Vec<Vec<[f32; 2]>>,
    pub category: String,
    pub done: oneshot::Sender<Result<(), String>>,
}

/// What every connection shares.
pub struct Ctx {
    pub token: String,
    pub state: Arc<Mutex<State>>,
    pub changed: watch::Receiver<u64>,
    pub submit: std::sync::mpsc::Sender<Submit>,
    /// The highest query id seen or handed out; the next sketch gets one more.
    pub last_query_id: Arc<AtomicU64>,
    connections: AtomicUsize,
    live: AtomicUsize,
}

impl Ctx {
    pub fn new(
        token: String,
        state: Arc<Mutex<State>>,
        changed: watch::Receiver<u64>,
        submit: std::sync::mpsc::Sender<Submit>,
        last_query_id: Arc<AtomicU64>,
    ) -> Self {
        Ctx {
            token,
            state,
            changed,
            submit,
            last_query_id,
            connections: AtomicUsize::new(0),
            live: AtomicUsize::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic elsewhere while holding the lock leaves plain data; keep serving it.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Compares a presented token with the run's in time that depends only on the length (every
/// token of a run has the same length, so that says nothing).
pub fn token_matches(given: &str, expected: &str) -> bool {
    let (a, b) = (given.as_bytes(), expected.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let diff = a
        .iter()
        .zip(b)
        .fold(0u8, |acc, (x, y)| acc | std::hint::black_box(x ^ y));
    std::hint::black_box(diff) == 0
}

/// A counted slot; released on drop.
struct Slot<'a>(&'a AtomicUsize);

impl<'a> Slot<'a> {
    fn take(counter: &'a AtomicUsize, max: usize) -> Option<Self> {
        let n = counter.fetch_add(1, Ordering::SeqCst);
        let slot = Slot(counter);
        (n < max).then_some(slot)
    }
}

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Accepts connections until `stop` changes.
pub async fn serve(listener: TcpListener, ctx: Arc<Ctx>, mut stop: watch::Receiver<bool>) {
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    let ctx = ctx.clone();
                    tokio::spawn(async move { connection(stream, ctx).await });
                }
                Err(e) => {
                    // Out of file descriptors and the like: wait a moment instead of spinning.
                    eprintln!("[station] accepting a connection failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            _ = stop.changed() => break,
        }
    }
}

/// A parsed request head.
pub struct Request {
    pub method: String,
    pub path: String,
    pub query: String,
    pub headers: Vec<(String, String)>,
    /// Bytes read past the head.
    pub rest: Vec<u8>,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    fn param(&self, name: &str) -> Option<&str> {
        self.query
            .split('&')
            .filter_map(|kv| kv.split_once('='))
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v)
    }

    fn token(&self) -> Option<&str> {
        self.param("token")
            .or_else(|| self.header("x-station-token"))
            .or_else(|| {
                self.header("authorization")
                    .and_then(|v| v.strip_prefix("Bearer "))
            })
    }
}

/// A response to send: status, content type, body.
pub struct Response {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Vec<u8>,
}

impl Response {
    fn json(status: u16, value: serde_json::Value) -> Self {
        Response {
            status,
            content_type: "application/json",
            body: value.to_string().into_bytes(),
        }
    }
    fn error(status: u16, message: impl Into<String>) -> Self {
        Self::json(status, json!({"error": message.into()}))
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        101 => "Switching Protocols",
        200 => "OK",
        204 => "No Content",
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        411 => "Length Required",
        413 => "Payload Too Large",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Internal Server Error",
    }
}

async fn write_response(stream: &mut TcpStream, r: &Response) -> std::io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\
         Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nReferrer-Policy: no-referrer\r\n",
        r.status,
        reason(r.status),
        r.content_type,
        r.body.len()
    );
    if r.content_type.starts_with("text/html") {
        // Everything the page needs comes from this server.
        head += "Content-Security-Policy: default-src 'self'; script-src 'unsafe-inline'; \
                 style-src 'unsafe-inline'; img-src 'self' blob: data:; connect-src 'self'\r\n";
    }
    head += "\r\n";
    stream.write_all(head.as_bytes()).await?;
    stream.write_all(&r.body).await?;
    stream.flush().await
}

/// Reads the request head; `Err` carries the response to refuse it with (`None`: just close).
async fn read_head(stream: &mut TcpStream) -> Result<Request, Option<Response>> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 4096];
    let end = loop {
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        if buf.len() > MAX_HEAD {
            return Err(Some(Response::error(
                431,
                "the request head is over 16 KiB",
            )));
        }
        let n = match tokio::time::timeout(READ_TIMEOUT, stream.read(&mut chunk)).await {
            Ok(Ok(0)) | Ok(Err(_)) | Err(_) => return Err(None),
            Ok(Ok(n)) => n,
        };
        buf.extend_from_slice(&chunk[..n]);
    };
    parse_head(&buf[..end], buf[end + 4..].to_vec()).map_err(Some)
}

/// Parses a request head (everything before the blank line; `rest` is what came after it) into
/// a [`Request`], or the 400 response that refuses it. Untrusted bytes: never panics.
pub fn parse_head(head: &[u8], rest: Vec<u8>) -> Result<Request, Response> {
    let head = String::from_utf8_lossy(head);
    let mut lines = head.split("\r\n");
    let mut first = lines.next().unwrap_or_default().split(' ');
    let (Some(method), Some(target)) = (first.next(), first.next()) else {
        return Err(Response::error(400, "malformed request line"));
    };
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_string(), v.trim().to_string()))
        .collect();
    Ok(Request {
        method: method.to_string(),
        path: path.to_string(),
        query: query.to_string(),
        headers,
        rest,
    })
}

/// Sends `r`, then reads and discards what the client still sends (up to a limit), so that it
/// sees the response instead of a reset from unread data.
async fn finish(mut stream: TcpStream, r: Response) {
    let _ = write_response(&mut stream, &r).await;
    let _ = stream.shutdown().await;
    let mut sink = [0u8; 16 << 10];
    let mut left = 8 * MAX_BODY;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while left > 0 {
        match tokio::time::timeout_at(deadline, stream.read(&mut sink)).await {
            Ok(Ok(n)) if n > 0 => left = left.saturating_sub(n),
            _ => break,
        }
    }
}

async fn connection(mut stream: TcpStream, ctx: Arc<Ctx>) {
    let Some(_slot) = Slot::take(&ctx.connections, MAX_CONNECTIONS) else {
        return finish(stream, Response::error(503, "too many connections")).await;
    };
    let req = match read_head(&mut stream).await {
        Ok(r) => r,
        Err(Some(r)) => return finish(stream, r).await,
        Err(None) => return,
    };
    // Browsers ask for this on their own, without the token.
    if req.path == "/favicon.ico" {
        let r = Response {
            status: 204,
            content_type: "image/x-icon",
            body: Vec::new(),
        };
        return finish(stream, r).await;
    }
    if !req.token().is_some_and(|t| token_matches(t, &ctx.token)) {
        let msg = "a token is required: open the URL `sketchgrasp station` printed (?token=...), \
                   or send it as the X-Station-Token header";
        let r = if req.path.starts_with("/api/") {
            Response::error(401, msg)
        } else {
            Response {
                status: 401,
                content_type: "text/plain; charset=utf-8",
                body: msg.as_bytes().to_vec(),
            }
        };
        return finish(stream, r).await;
    }
    if let Some(origin) = req.header("origin") {
        let own = format!("http://{}", req.header("host").unwrap_or_default());
        if origin != own {
            let msg = format!("Origin {origin:?} is not this station ({own})");
            return finish(stream, Response::error(403, msg)).await;
        }
    }
    let r = match (req.method.as_str(), req.path.as_str()) {
        ("GET", "/") | ("GET", "/index.html") => Response {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: PAGE.as_bytes().to_vec(),
        },
        ("GET", "/api/state") => Response::json(200, ctx.lock().to_json()),
        ("GET", "/api/frame.jpg") => {
            let view = ctx.lock().view.clone();
            match view {
                Some(v) => Response {
                    status: 200,
                    content_type: "image/jpeg",
                    body: v.annotated_jpeg().to_vec(),
                },
                None => Response::error(503, "no camera frame yet"),
            }
        }
        ("POST", "/api/sketch") => match read_body(&mut stream, &req).await {
            Ok(body) => post_sketch(&ctx, &body).await,
            Err(r) => return finish(stream, r).await,
        },
        ("GET", "/api/live") => return upgrade(stream, req, ctx.clone()).await,
        (
            _,
            "/" | "/index.html" | "/api/state" | "/api/frame.jpg" | "/api/sketch" | "/api/live",
        ) => Response::error(
            405,
            format!("{} is not allowed on {}", req.method, req.path),
        ),
        _ => Response::error(404, format!("no such page: {}", req.path)),
    };
    finish(stream, r).await
}

async fn read_body(stream: &mut TcpStream, req: &Request) -> Result<Vec<u8>, Response> {
    if req.header("transfer-encoding").is_some() {
        return Err(Response::error(
            411,
            "send the body with a Content-Length, not chunked",
        ));
    }
    let len: usize = match req.header("content-length").map(str::parse) {
        Some(Ok(n)) => n,
        Some(Err(_)) => return Err(Response::error(400, "Content-Length is not a number")),
        None => return Err(Response::error(411, "a Content-Length is required")),
    };
    if len > MAX_BODY {
        return Err(Response::error(
            413,
            format!("the body is {len} bytes; at most {MAX_BODY}"),
        ));
    }
    if req
        .header("expect")
        .is_some_and(|e| e.eq_ignore_ascii_case("100-continue"))
    {
        let _ = stream.write_all(b"HTTP/1.1 100 Continue\r\n\r\n").await;
    }
    let mut body = req.rest.clone();
    body.truncate(len);
    let mut chunk = vec![0u8; 16 << 10];
    while body.len() < len {
        match tokio::time::timeout(READ_TIMEOUT, stream.read(&mut chunk)).await {
            Ok(Ok(n)) if n > 0 => {
                let take = n.min(len - body.len());
                body.extend_from_slice(&chunk[..take]);
            }
            _ => return Err(Response::error(400, "the body ended before Content-Length")),
        }
    }
    Ok(body)
}

async fn post_sketch(ctx: &Ctx, body: &[u8]) -> Response {
    let sketch = match crate::sketch_input::parse(body) {
        Ok(s) => s,
        Err(msg) => return Response::error(400, msg),
    };
    let id = ctx.last_query_id.fetch_add(1, Ordering::SeqCst) + 1;
    let query = match sketch.to_query(id) {
        Ok(q) => Box::new(q),
        Err(msg) => return Response::error(400, msg),
    };
    let (done, result) = oneshot::channel();
    let submit = Submit {
        query,
        strokes: sketch.strokes,
        category: sketch.category,
        done,
    };
    if ctx.submit.send(submit).is_err() {
        return Response::error(503, "the station is shutting down");
    }
    match tokio::time::timeout(Duration::from_secs(5), result).await {
        Ok(Ok(Ok(()))) => Response::json(200, json!({"query_id": id})),
        Ok(Ok(Err(e))) => Response::error(503, format!("publishing the query failed: {e}")),
        _ => Response::error(503, "the query was not published in 5 s"),
    }
}

async fn upgrade(mut stream: TcpStream, req: Request, ctx: Arc<Ctx>) {
    let is_ws = req
        .header("upgrade")
        .is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    let Some(key) = req.header("sec-websocket-key").filter(|_| is_ws) else {
        let r = Response::error(400, "/api/live is a WebSocket: send Upgrade: websocket");
        return finish(stream, r).await;
    };
    let Some(_slot) = Slot::take(&ctx.live, MAX_LIVE) else {
        return finish(stream, Response::error(503, "too many live clients")).await;
    };
    let accept = tokio_tungstenite::tungstenite::handshake::derive_accept_key(key.as_bytes());
    let head = format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Accept: {accept}\r\n\r\n"
    );
    if stream.write_all(head.as_bytes()).await.is_err() {
        return;
    }
    let ws = WebSocketStream::from_partially_read(stream, req.rest, Role::Server, None).await;
    live(ws, &ctx).await;
}

/// Sends the newest state (and frame, when it changed) after every change until the client goes.
async fn live(ws: WebSocketStream<TcpStream>, ctx: &Ctx) {
    let (mut tx, mut rx) = ws.split();
    // The reader only notices the client leaving (and lets tungstenite answer pings).
    let (gone_tx, mut gone) = oneshot::channel::<()>();
    let reader = tokio::spawn(async move {
        while let Some(Ok(m)) = rx.next().await {
            if m.is_close() {
                break;
            }
        }
        let _ = gone_tx.send(());
    });
    let mut changed = ctx.changed.clone();
    let mut shown: Option<Arc<View>> = None;
    loop {
        changed.borrow_and_update();
        let (mut doc, view) = {
            let st = ctx.lock();
            (st.to_json(), st.view.clone())
        };
        doc["type"] = json!("state");
        let text = Message::text(doc.to_string());
        if !matches!(
            tokio::time::timeout(SEND_TIMEOUT, tx.send(text)).await,
            Ok(Ok(()))
        ) {
            break;
        }
        let new_frame = match (&view, &shown) {
            (Some(v), Some(s)) => !Arc::ptr_eq(v, s),
            (Some(_), None) => true,
            _ => false,
        };
        if let (true, Some(v)) = (new_frame, view) {
            let jpeg = Message::binary(v.jpeg().to_vec());
            if !matches!(
                tokio::time::timeout(SEND_TIMEOUT, tx.send(jpeg)).await,
                Ok(Ok(()))
            ) {
                break;
            }
            shown = Some(v);
        }
        tokio::select! {
            r = changed.changed() => if r.is_err() { break },
            _ = &mut gone => break,
        }
    }
    reader.abort();
    let _ = tx.close().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_compare_whole() {
        assert!(token_matches("abc123", "abc123"));
        assert!(!token_matches("abc124", "abc123"));
        assert!(!token_matches("abc12", "abc123"));
        assert!(!token_matches("", "abc123"));
    }
}
