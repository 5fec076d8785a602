//! A minimal HTTP/1.1 server on the standard library, enough for a local live view: one request
//! per connection (`Connection: close`), the method, the path and the query string; bodies are
//! read and ignored (every parameter travels in the query).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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
        let line = read_line(reader)?;
        let mut parts = line.split_whitespace();
        let (Some(method), Some(target), Some(version), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(format!("malformed request line {line:?}"));
        };
        if !version.starts_with("HTTP/1.") {
            return Err(format!("unsupported protocol {version:?}"));
        }
        let mut body_len = 0usize;
        for n in 0.. {
            if n == MAX_HEADERS {
                return Err("too many header lines".into());
            }
            let h = read_line(reader)?;
            if h.is_empty() {
                break;
            }
            if let Some((k, v)) = h.split_once(':')
                && k.trim().eq_ignore_ascii_case("content-length")
            {
                body_len = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("malformed Content-Length {:?}", v.trim()))?;
            }
        }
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
        .take(MAX_LINE as u64 + 1)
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

fn handle_connection<H: Fn(&Request) -> Response>(stream: TcpStream, handler: &H) {
    // A client that stalls cannot hold its thread for long.
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(5)));
    let Ok(read_half) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(read_half);
    let response = match Request::read(&mut reader) {
        Ok(req) => handler(&req),
        Err(e) => Response::error(400, e),
    };
    let mut w = stream;
    // The client may have gone; nothing to do about it.
    let _ = response.write_to(&mut w);
}

/// Serve `listener` until `stop` is set (checked every few milliseconds): each connection gets
/// its own thread, one request, `handler`'s response, and is closed.
pub fn serve<H>(listener: &TcpListener, handler: &H, stop: &AtomicBool) -> std::io::Result<()>
where
    H: Fn(&Request) -> Response + Sync,
{
    listener.set_nonblocking(true)?;
    std::thread::scope(|scope| {
        while !stop.load(Ordering::Relaxed) {
            match listener.accept() {
                Ok((stream, _)) => {
                    stream.set_nonblocking(false)?;
                    scope.spawn(move || handle_connection(stream, handler));
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    })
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
