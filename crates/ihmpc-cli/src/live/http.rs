//! The live views' HTTP server: [hyper]'s HTTP/1.1 on a small tokio runtime, one request per
//! connection (`Connection: close`). Every parameter travels in the query string; a request
//! body is read (at most [`MAX_BODY`] bytes) and ignored.
//!
//! Only requests addressed to this server are answered ([`Hosts`]): a foreign `Host` header
//! (DNS rebinding) or a foreign `Origin` header (another web page) gets 403, so that no other
//! page open in the user's browser can drive a session. A connection costs a task, not a
//! thread, so slow clients do not starve the others; the application's handler answers
//! commands on tokio's blocking threads, so one waiting for the application's state holds up
//! no connection, and reads (`GET`) at once ([`serve`]).

use http_body_util::{BodyExt, Full, Limited};
use hyper::StatusCode;
use hyper::body::{Bytes, Incoming};
use hyper::header::{self, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::convert::Infallible;
use std::future::{Future, poll_fn};
use std::net::TcpListener;
use std::pin::pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::Poll;
use std::time::Duration;
use tokio::sync::{Notify, Semaphore};
use tokio::time::timeout;

/// Largest request head accepted, request line and headers (bytes; more gets 431).
pub const MAX_HEAD: usize = 8 * 1024;
/// Most header lines accepted (more gets 431).
pub const MAX_HEADERS: usize = 100;
/// Largest request body read (and discarded; more gets 400).
pub const MAX_BODY: usize = 64 * 1024;
/// Longest time a request's head, and then its body, may take to arrive; a connection still
/// sending its head then is closed, one still sending its body gets 400.
pub const REQUEST_DEADLINE: Duration = Duration::from_secs(5);
/// Longest time a client may take to receive an answer once it is ready; a connection still
/// open then is closed. (The handler itself has no deadline: its work is bounded by the
/// application.)
pub const ANSWER_DEADLINE: Duration = Duration::from_secs(10);
/// Most connections served at once; further ones wait in the listen queue until one ends.
pub const MAX_CONNECTIONS: usize = 512;
/// Most handlers running at once (threads); further requests wait for one to finish.
pub const MAX_HANDLERS: usize = 64;
/// How often the accept loop looks at its stop flag.
const TICK: Duration = Duration::from_millis(20);

/// A request as the application sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    /// `GET`, `POST`, ...
    pub method: String,
    /// The path without the query string, percent-decoded (`/api/state`).
    pub path: String,
    /// The query parameters in order, percent-decoded (`+` is a space), each name once.
    pub query: Vec<(String, String)>,
}

impl Request {
    /// The request for `target` (`/api/push?dvx=1`): the path and the query parameters,
    /// percent-decoded. The error says what was malformed; a parameter given twice is an
    /// error naming it.
    pub fn parse(method: &str, target: &str) -> Result<Request, String> {
        let (path, query) = target.split_once('?').unwrap_or((target, ""));
        let mut params: Vec<(String, String)> = Vec::new();
        for kv in query.split('&').filter(|kv| !kv.is_empty()) {
            let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
            let (k, v) = (percent_decode(k)?, percent_decode(v)?);
            if params.iter().any(|(seen, _)| *seen == k) {
                return Err(format!("parameter `{k}` given more than once"));
            }
            params.push((k, v));
        }
        Ok(Request {
            method: method.to_string(),
            path: percent_decode(path)?,
            query: params,
        })
    }

    /// The value of query parameter `name`.
    pub fn param(&self, name: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

/// Decode `%XX` escapes and `+` (a space) of a URL component.
pub fn percent_decode(s: &str) -> Result<String, String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = b
                    .get(i + 1..i + 3)
                    .filter(|h| h.iter().all(u8::is_ascii_hexdigit))
                    .and_then(|h| std::str::from_utf8(h).ok())
                    .and_then(|h| u8::from_str_radix(h, 16).ok())
                    .ok_or_else(|| format!("malformed escape in {s:?}"))?;
                out.push(hex);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).map_err(|_| format!("{s:?} does not decode to UTF-8"))
}

/// A response: status, content type and body.
#[derive(Clone, Debug, PartialEq)]
pub struct Response {
    /// HTTP status code.
    pub status: u16,
    /// `Content-Type` header.
    pub content_type: &'static str,
    /// The body.
    pub body: Vec<u8>,
    /// The longest time the request held the application's state, sent as
    /// `Server-Timing: hold;dur=MILLISECONDS` (none: it did not take it).
    pub hold: Option<Duration>,
}

impl Response {
    /// `200 OK` with a JSON body (serialized).
    pub fn json(body: Vec<u8>) -> Self {
        Response {
            status: 200,
            content_type: "application/json",
            body,
            hold: None,
        }
    }

    /// An error status with the JSON body `{"error": message}`.
    pub fn error(status: u16, message: impl Into<String>) -> Self {
        Response {
            status,
            content_type: "application/json",
            body: serde_json::json!({ "error": message.into() })
                .to_string()
                .into_bytes(),
            hold: None,
        }
    }

    /// `200 OK` with an HTML page.
    pub fn html(page: &str) -> Self {
        Response {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: page.as_bytes().to_vec(),
            hold: None,
        }
    }

    fn into_hyper(self) -> hyper::Response<Full<Bytes>> {
        let mut r = hyper::Response::new(Full::new(Bytes::from(self.body)));
        *r.status_mut() = StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let h = r.headers_mut();
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static(self.content_type));
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
        if let Some(d) = self.hold
            && let Ok(v) = HeaderValue::from_str(&format!("hold;dur={:.3}", d.as_secs_f64() * 1e3))
        {
            h.insert("server-timing", v);
        }
        r
    }
}

/// The addresses a server answers to: `127.0.0.1`, `localhost`, `[::1]` and the host it was
/// told to listen on, each with its port (and without it on port 80, as browsers send it).
/// A request whose `Host` header (or absolute target) names another, or whose `Origin` header
/// is not `http://` and one of them (`null` included), is refused. A request without `Host`
/// comes from no browser and is answered; one without `Origin` is a browser's same-origin
/// `GET` or a program's request, and is answered too.
#[derive(Clone, Debug, PartialEq)]
pub struct Hosts {
    port: u16,
    names: Vec<String>,
}

impl Hosts {
    /// The loopback names and `host` (an address or name given to listen on, such as
    /// `--host`'s; an IPv6 address with or without brackets), on `port`.
    pub fn new(port: u16, host: Option<&str>) -> Self {
        let mut names: Vec<String> = ["127.0.0.1", "localhost", "[::1]"].map(String::from).into();
        if let Some(h) = host
            .map(|h| h.trim().to_ascii_lowercase())
            .filter(|h| !h.is_empty())
        {
            let h = if h.contains(':') && !h.starts_with('[') {
                format!("[{h}]")
            } else {
                h
            };
            if !names.contains(&h) {
                names.push(h);
            }
        }
        Hosts { port, names }
    }

    /// Whether `authority` (`name:port`, a `Host` header's value) is one of this server's.
    pub fn accepts(&self, authority: &str) -> bool {
        let a = authority.to_ascii_lowercase();
        let (name, port) = match a.rsplit_once(':') {
            Some((name, port)) if !port.contains(']') => (name, port.parse::<u16>().ok()),
            _ => (a.as_str(), Some(80)),
        };
        port == Some(self.port) && self.names.iter().any(|n| n == name)
    }

    /// Check a request's `Host` (and the authority of an absolute target) and `Origin` headers:
    /// the error, status 403 (400 for a header given twice), names the header.
    fn check(&self, parts: &hyper::http::request::Parts) -> Result<(), Response> {
        let one = |name: header::HeaderName, shown: &str| -> Result<Option<String>, Response> {
            let mut values = parts.headers.get_all(name).iter();
            match (values.next(), values.next()) {
                (None, _) => Ok(None),
                (Some(v), None) => Ok(Some(String::from_utf8_lossy(v.as_bytes()).into_owned())),
                _ => Err(Response::error(400, format!("more than one `{shown}` header"))),
            }
        };
        let page = format!("http://127.0.0.1:{}/", self.port);
        let authority = parts.uri.authority().map(|a| a.as_str().to_string());
        for host in [authority, one(header::HOST, "Host")?].into_iter().flatten() {
            if !self.accepts(&host) {
                return Err(Response::error(
                    403,
                    format!("the `Host` header {host:?} is not this server's address; open {page}"),
                ));
            }
        }
        if let Some(origin) = one(header::ORIGIN, "Origin")?
            && !origin.strip_prefix("http://").is_some_and(|a| self.accepts(a))
        {
            return Err(Response::error(
                403,
                format!("the `Origin` header {origin:?} is not this server's page; only {page} may use it"),
            ));
        }
        Ok(())
    }
}

/// What every connection shares.
struct App<H> {
    hosts: Hosts,
    handler: H,
}

impl<H: Fn(&Request) -> Response + Send + Sync + 'static> App<H> {
    async fn answer(self: Arc<Self>, req: hyper::Request<Incoming>) -> Response {
        let (parts, body) = req.into_parts();
        if let Err(r) = self.hosts.check(&parts) {
            return r;
        }
        let target = parts.uri.path_and_query().map_or("/", |p| p.as_str());
        let request = match Request::parse(parts.method.as_str(), target) {
            Ok(r) => r,
            Err(e) => return Response::error(400, e),
        };
        match timeout(REQUEST_DEADLINE, Limited::new(body, MAX_BODY).collect()).await {
            Err(_) => return Response::error(400, "the request body took too long to arrive"),
            Ok(Err(e)) => {
                return Response::error(
                    400,
                    format!("reading the request body (at most {MAX_BODY} bytes): {e}"),
                );
            }
            Ok(Ok(_)) => {}
        }
        if parts.method == hyper::Method::GET {
            return (self.handler)(&request);
        }
        tokio::task::spawn_blocking(move || (self.handler)(&request))
            .await
            .unwrap_or_else(|_| Response::error(500, "the request's handler failed"))
    }
}

/// Serve `listener` with `handler` until `stop` is set (looked at every few milliseconds).
/// Every request addressed to `hosts` goes to `handler`, every other gets 403. `handler`
/// answers a `GET` on the connections' own threads, so it must answer those at once (read
/// only what no command holds for long); every other method it answers on a blocking thread
/// (at most [`MAX_HANDLERS`] at once; further requests wait for one), where it may wait for
/// the application's state. At most [`MAX_CONNECTIONS`] are open at once; a failed `accept`
/// (out of file descriptors, an aborted connection) is retried after a pause rather than
/// ending the server. Handlers still running a second after `stop` are left to finish on
/// their own.
pub fn serve<H>(listener: &TcpListener, hosts: Hosts, handler: H, stop: &AtomicBool) -> std::io::Result<()>
where
    H: Fn(&Request) -> Response + Send + Sync + 'static,
{
    let listener = listener.try_clone()?;
    listener.set_nonblocking(true)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .max_blocking_threads(MAX_HANDLERS)
        .thread_name("ihmpc-live-http")
        .enable_io()
        .enable_time()
        .build()?;
    let app = Arc::new(App { hosts, handler });
    let served = runtime.block_on(accept(listener, app, stop));
    runtime.shutdown_timeout(Duration::from_secs(1));
    served
}

async fn accept<H>(listener: TcpListener, app: Arc<App<H>>, stop: &AtomicBool) -> std::io::Result<()>
where
    H: Fn(&Request) -> Response + Send + Sync + 'static,
{
    let listener = tokio::net::TcpListener::from_std(listener)?;
    let slots = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    let mut http = http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(REQUEST_DEADLINE)
        .keep_alive(false)
        .max_headers(MAX_HEADERS)
        .max_header_size(MAX_HEAD);
    while !stop.load(Ordering::Relaxed) {
        let Ok(Ok(slot)) = timeout(TICK, slots.clone().acquire_owned()).await else {
            continue;
        };
        let stream = match timeout(TICK, listener.accept()).await {
            Err(_) => continue,
            Ok(Ok((stream, _))) => stream,
            Ok(Err(_)) => {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let (app, http) = (app.clone(), http.clone());
        tokio::spawn(async move {
            let _slot = slot;
            let _ = stream.set_nodelay(true);
            let answered = Arc::new(Notify::new());
            let ready = answered.clone();
            let service = service_fn(move |req| {
                let (app, ready) = (app.clone(), ready.clone());
                async move {
                    let answer = app.answer(req).await.into_hyper();
                    ready.notify_one();
                    Ok::<_, Infallible>(answer)
                }
            });
            // The client may go at any time, or be too slow; nothing to do about either.
            let mut conn = pin!(http.serve_connection(TokioIo::new(stream), service));
            let mut ready = pin!(answered.notified());
            let closed = poll_fn(|cx| match conn.as_mut().poll(cx) {
                Poll::Ready(_) => Poll::Ready(true),
                Poll::Pending => ready.as_mut().poll(cx).map(|()| false),
            })
            .await;
            if !closed {
                let _ = timeout(ANSWER_DEADLINE, conn).await;
            }
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_path_and_decoded_query() {
        let r = Request::parse("POST", "/api/push?dvx=1.5&dvz=-0.25&name=a%20b+c").expect("valid");
        assert_eq!(r.method, "POST");
        assert_eq!(r.path, "/api/push");
        assert_eq!(r.param("dvx"), Some("1.5"));
        assert_eq!(r.param("dvz"), Some("-0.25"));
        assert_eq!(r.param("name"), Some("a b c"));
        assert_eq!(r.param("missing"), None);
        assert_eq!(
            Request::parse("GET", "/a?&&b").expect("valid").query,
            [("b".into(), String::new())]
        );
    }

    #[test]
    fn a_parameter_given_twice_is_an_error_naming_it() {
        let e = Request::parse("POST", "/api/step?n=1&n=5000").expect_err("duplicate");
        assert!(e.contains("`n`"), "{e}");
        let e = Request::parse("POST", "/api/push?dvx=1&dv%78=2").expect_err("the same name, escaped");
        assert!(e.contains("`dvx`"), "{e}");
    }

    #[test]
    fn malformed_escapes_are_errors() {
        for target in ["/a?b=%zz", "/a?b=%+f", "/a?b=%4", "/a?%ff=1", "/%c3"] {
            assert!(Request::parse("GET", target).is_err(), "{target}");
        }
    }

    #[test]
    fn only_this_servers_addresses_are_accepted() {
        let hosts = Hosts::new(8000, Some("My-Laptop.local"));
        for ok in [
            "127.0.0.1:8000",
            "localhost:8000",
            "LOCALHOST:8000",
            "[::1]:8000",
            "my-laptop.local:8000",
        ] {
            assert!(hosts.accepts(ok), "{ok}");
        }
        for refused in [
            "evil.example:8000",
            "127.0.0.1:8001",
            "127.0.0.1",
            "localhost",
            "localhost:",
            "[::1]",
            "127.0.0.1.evil.example:8000",
            "",
        ] {
            assert!(!hosts.accepts(refused), "{refused}");
        }
        let on_80 = Hosts::new(80, Some("::1"));
        assert!(on_80.accepts("localhost") && on_80.accepts("[::1]") && on_80.accepts("[::1]:80"));
        assert!(!on_80.accepts("evil.example"));
    }

    #[test]
    fn a_response_carries_its_status_type_and_hold() {
        let mut r = Response::error(403, "no");
        r.hold = Some(Duration::from_micros(1500));
        let h = r.into_hyper();
        assert_eq!(h.status(), 403);
        assert_eq!(h.headers()[header::CONTENT_TYPE], "application/json");
        assert_eq!(h.headers()["server-timing"], "hold;dur=1.500");
        assert_eq!(
            Response::html("<p>").into_hyper().headers().get("server-timing"),
            None
        );
    }
}
