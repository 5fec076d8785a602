//! A minimal HTTP/1.1 server on the standard library, enough for a local live view: one request
//! per connection (`Connection: close`), the method, the path and the query string; bodies are
//! read and ignored (every parameter travels in the query).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Longest request line or header line accepted (bytes).
const MAX_LINE: usize = 8 * 1024;
/// Most header lines accepted.
const MAX_HEADERS: usize = 100;
/// Largest body read (and discarded).
const MAX_BODY: usize = 64 * 1024;

/// A parsed request.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    /// `GET`, `POST`, ...
    pub method: String,
    /// The path without the query string, percent-decoded (`/api/state`).
    pub path: String,
    /// The query parameters in order, percent-decoded (`+` is a space).
    pub query: Vec<(String, String)>,
}

impl Request {
    /// The first value of query parameter `name`.
    pub fn param(&self, name: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// Parse a request from `reader`: request line, headers, and a `Content-Length` body (read
    /// and dropped). The error says what was malformed.
    pub fn read(reader: &mut impl BufRead) -> Result<Request, String> {
        // A server should ignore at least one empty line before the request line (RFC 9112).
        let mut line = read_line(reader)?;
        for _ in 0..2 {
            if !line.is_empty() {
                break;
            }
            line = read_line(reader)?;
        }
        let mut parts = line.split_whitespace();
        let (Some(method), Some(target), Some(version), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(format!("malformed request line {line:?}"));
        };
        if !version.starts_with("HTTP/1.") {
            return Err(format!("unsupported protocol {version:?}"));
        }
        let mut body_len: Option<usize> = None;
        let mut headers = 0;
        loop {
            let h = read_line(reader)?;
            if h.is_empty() {
                break;
            }
            headers += 1;
            if headers > MAX_HEADERS {
                return Err(format!("more than {MAX_HEADERS} header lines"));
            }
            let Some((k, v)) = h.split_once(':') else {
                return Err(format!("malformed header line {h:?}"));
            };
            if k.trim().eq_ignore_ascii_case("transfer-encoding") {
                return Err("request bodies must have a Content-Length".into());
            }
            if k.trim().eq_ignore_ascii_case("content-length") {
                let n = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("malformed Content-Length {:?}", v.trim()))?;
                if body_len.is_some_and(|m| m != n) {
                    return Err("conflicting Content-Length headers".into());
                }
                body_len = Some(n);
            }
        }
        let body_len = body_len.unwrap_or(0);
        if body_len > MAX_BODY {
            return Err(format!("body of {body_len} bytes is larger than {MAX_BODY}"));
        }
        let mut sink = vec![0u8; body_len];
        reader
            .read_exact(&mut sink)
            .map_err(|e| format!("reading the body: {e}"))?;
        let (path, query) = target.split_once('?').unwrap_or((target, ""));
        let query = query
            .split('&')
            .filter(|kv| !kv.is_empty())
            .map(|kv| {
                let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
                Ok((percent_decode(k)?, percent_decode(v)?))
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(Request {
            method: method.to_string(),
            path: percent_decode(path)?,
            query,
        })
    }
}

fn read_line(reader: &mut impl BufRead) -> Result<String, String> {
    let mut buf = Vec::new();
    let n = reader
        .take(MAX_LINE as u64)
        .read_until(b'\n', &mut buf)
        .map_err(|e| format!("reading the request: {e}"))?;
    if n == 0 {
        return Err("connection closed before the request ended".into());
    }
    if !buf.ends_with(b"\n") {
        return Err(format!("a request line longer than {MAX_LINE} bytes"));
    }
    while buf.last().is_some_and(|b| *b == b'\n' || *b == b'\r') {
        buf.pop();
    }
    String::from_utf8(buf).map_err(|_| "the request is not UTF-8".into())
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
}

impl Response {
    /// `200 OK` with a JSON body.
    pub fn json(value: &serde_json::Value) -> Self {
        Response {
            status: 200,
            content_type: "application/json",
            body: value.to_string().into_bytes(),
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
        }
    }

    /// `200 OK` with an HTML page.
    pub fn html(page: &str) -> Self {
        Response {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: page.as_bytes().to_vec(),
        }
    }

    fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let reason = match self.status {
            200 => "OK",
            400 => "Bad Request",
            404 => "Not Found",
            405 => "Method Not Allowed",
            409 => "Conflict",
            500 => "Internal Server Error",
            503 => "Service Unavailable",
            _ => "Error",
        };
        write!(
            w,
            "HTTP/1.1 {} {reason}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
            self.status,
            self.content_type,
            self.body.len()
        )?;
        w.write_all(&self.body)?;
        w.flush()
    }
}

/// Longest time one request may take to arrive (s).
const REQUEST_DEADLINE: Duration = Duration::from_secs(5);
/// Most connections served at once; more get `503` at once.
pub const MAX_CONNECTIONS: usize = 64;

/// A reader that fails once its deadline has passed, so that a client sending a byte now and
/// then cannot hold a thread.
struct Deadline<R> {
    inner: R,
    end: Instant,
}

impl<R: Read> Read for Deadline<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if Instant::now() >= self.end {
            return Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                "the request took too long to arrive",
            ));
        }
        self.inner.read(buf)
    }
}

fn handle_connection<H: Fn(&Request) -> Response>(stream: TcpStream, handler: &H) {
    // Each read waits at most a second; the whole request at most REQUEST_DEADLINE.
    let _ = stream.set_read_timeout(Some(Duration::from_secs(1)));
    let _ = stream.set_write_timeout(Some(REQUEST_DEADLINE));
    let Ok(read_half) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(Deadline {
        inner: read_half,
        end: Instant::now() + REQUEST_DEADLINE,
    });
    let response = match Request::read(&mut reader) {
        Ok(req) => handler(&req),
        Err(e) => Response::error(400, e),
    };
    let mut w = stream;
    // The client may have gone; nothing to do about it.
    let _ = response.write_to(&mut w);
}

/// Decrements the open-connection count when a connection's thread ends.
struct Slot<'a>(&'a AtomicUsize);

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Serve `listener` until `stop` is set (checked every few milliseconds): each connection gets
/// its own thread, one request, `handler`'s response, and is closed. At most
/// [`MAX_CONNECTIONS`] are served at once (more get `503`); a failed `accept` (out of file
/// descriptors, an aborted connection) is retried after a pause rather than ending the server.
pub fn serve<H>(listener: &TcpListener, handler: &H, stop: &AtomicBool) -> std::io::Result<()>
where
    H: Fn(&Request) -> Response + Sync,
{
    listener.set_nonblocking(true)?;
    let open = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        while !stop.load(Ordering::Relaxed) {
            match listener.accept() {
                Ok((stream, _)) => {
                    if stream.set_nonblocking(false).is_err() {
                        continue;
                    }
                    if open.fetch_add(1, Ordering::Relaxed) >= MAX_CONNECTIONS {
                        open.fetch_sub(1, Ordering::Relaxed);
                        let mut w = stream;
                        let _ = w.set_write_timeout(Some(Duration::from_millis(100)));
                        let _ = Response::error(503, "too many connections").write_to(&mut w);
                        continue;
                    }
                    let slot = Slot(&open);
                    // If the system refuses a thread the connection (moved into the closure)
                    // is dropped and its slot freed.
                    let _ = std::thread::Builder::new().spawn_scoped(scope, move || {
                        let _slot = slot;
                        handle_connection(stream, handler)
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Request, String> {
        Request::read(&mut std::io::Cursor::new(text.as_bytes().to_vec()))
    }

    #[test]
    fn parses_method_path_and_decoded_query() {
        let r = parse("POST /api/push?dvx=1.5&dvz=-0.25&name=a%20b+c HTTP/1.1\r\nHost: x\r\n\r\n")
            .expect("a valid request");
        assert_eq!(r.method, "POST");
        assert_eq!(r.path, "/api/push");
        assert_eq!(r.param("dvx"), Some("1.5"));
        assert_eq!(r.param("dvz"), Some("-0.25"));
        assert_eq!(r.param("name"), Some("a b c"));
        assert_eq!(r.param("missing"), None);
    }

    #[test]
    fn an_empty_line_before_the_request_is_ignored() {
        let r = parse("\r\nGET /api/state HTTP/1.1\r\n\r\n").expect("valid");
        assert_eq!(r.path, "/api/state");
    }

    #[test]
    fn a_slow_request_meets_its_deadline() {
        struct Drip;
        impl Read for Drip {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                std::thread::sleep(Duration::from_millis(20));
                buf[0] = b'a';
                Ok(1)
            }
        }
        let mut r = BufReader::new(Deadline {
            inner: Drip,
            end: Instant::now() + Duration::from_millis(200),
        });
        let err = Request::read(&mut r).expect_err("never ends");
        assert!(err.contains("too long"), "{err}");
    }

    #[test]
    fn reads_and_drops_a_body() {
        let r = parse("POST /x HTTP/1.1\r\nContent-Length: 5\r\n\r\nhello").expect("valid");
        assert_eq!(r.path, "/x");
        assert!(parse("POST /x HTTP/1.1\r\nContent-Length: 9\r\n\r\nhello").is_err());
    }

    #[test]
    fn malformed_requests_are_errors() {
        assert!(parse("GET\r\n\r\n").is_err());
        assert!(parse("GET / SPDY/3\r\n\r\n").is_err());
        assert!(parse("GET /a?b=%zz HTTP/1.1\r\n\r\n").is_err());
        assert!(parse("GET /a?b=%+f HTTP/1.1\r\n\r\n").is_err());
        assert!(parse("GET /a?b=%4 HTTP/1.1\r\n\r\n").is_err());
        assert!(parse("GET / HTTP/1.1\r\nno colon\r\n\r\n").is_err());
        assert!(parse("POST / HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n").is_err());
        assert!(parse("POST / HTTP/1.1\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\nab").is_err());
        let many = format!("GET / HTTP/1.1\r\n{}\r\n", "A: b\r\n".repeat(MAX_HEADERS + 1));
        assert!(parse(&many).is_err());
        let enough = format!("GET / HTTP/1.1\r\n{}\r\n", "A: b\r\n".repeat(MAX_HEADERS));
        assert!(parse(&enough).is_ok());
        assert!(parse("GET / HTTP/1.1\r\nContent-Length: lots\r\n\r\n").is_err());
        assert!(parse("").is_err());
        let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(MAX_LINE + 10));
        assert!(parse(&long).is_err());
    }

    #[test]
    fn a_response_carries_its_length() {
        let mut out = Vec::new();
        Response::error(400, "bad `dvx`")
            .write_to(&mut out)
            .expect("writes");
        let text = String::from_utf8(out).expect("utf-8");
        assert!(text.starts_with("HTTP/1.1 400 Bad Request\r\n"));
        let body = r#"{"error":"bad `dvx`"}"#;
        assert!(text.contains(&format!("Content-Length: {}\r\n", body.len())));
        assert!(text.ends_with(body));
    }
}
