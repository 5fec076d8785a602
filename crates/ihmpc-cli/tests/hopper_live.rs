//! The hopper's live view: the session is the experiments' closed loop, its commands check
//! their input, and the HTTP API answers as documented.

use ihmpc::model::Vector;
use ihmpc_cli::live::hopper::{HopperLive, LiveOptions, LiveStart, Status, serve};
use ihmpc_paper::experiments::hopper::{GaitConfig, GaitStage, ValueStage};
use ihmpc_paper::experiments::hopper_pipeline as hp;
use ihmpc_paper::experiments::hopper_trials::{
    self as ht, Controller, Offline, StartDistribution, StartKind,
};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

fn offline() -> &'static (GaitStage, ValueStage) {
    static OFFLINE: OnceLock<(GaitStage, ValueStage)> = OnceLock::new();
    OFFLINE.get_or_init(|| hp::offline(&GaitConfig::default()).expect("offline stages"))
}

fn session() -> HopperLive {
    let (gait, fit) = offline();
    HopperLive::new(gait.clone(), fit, LiveOptions::default()).expect("session")
}

#[test]
fn the_session_is_the_experiments_closed_loop() {
    let (gait, fit) = offline();
    let mut live = session();
    live.advance_by(60).expect("steps");
    // The same planner, plant (the experiments' default physics) and start through `simulate`
    // give the same states, bit for bit.
    let off = Offline {
        gait,
        value: &fit.value,
        restart_every_step: true,
    };
    let mut planner = off.planner(Controller::Ihmpc, 10).expect("planner");
    let plant = hp::PlantSettings::default()
        .plant(gait.hopper.config())
        .expect("plant");
    let run = ht::simulate(&mut planner, &plant, &gait.cycle.states[0], 60, &[]).expect("run");
    assert_eq!(live.state(), &run.states[60]);
    let s = live.snapshot();
    assert_eq!(s.step, 60);
    assert!((s.time - 1.2).abs() < 1e-12);
    assert_eq!(s.time_step, 0.02);
    assert_eq!(s.status, Status::Running);
    assert_eq!(s.plan.len(), 11, "the plan's states over the horizon");
    assert!(
        (s.mean_speed - gait.summary.mean_speed).abs() < 0.05,
        "on the cycle it hops at the cycle's speed: {} vs {}",
        s.mean_speed,
        gait.summary.mean_speed
    );
    assert!(s.iterations <= 2);
    assert!((s.cost - s.cycle_cost).abs() < 0.5 * s.cycle_cost + 50.0);
    // The points drawn are the plant's, and the COM is the plant's.
    assert_eq!(s.points, gait.hopper.points(live.state()));
    assert_eq!(s.com, gait.hopper.com(live.state()).0);
}

#[test]
fn a_push_adds_to_the_com_velocity_and_the_hopper_recovers() {
    let mut live = session();
    live.advance_by(20).expect("steps");
    let before = *live.state();
    live.push([1.0, -0.5]).expect("push");
    let after = *live.state();
    assert_eq!(after[5], before[5] + 1.0);
    assert_eq!(after[6], before[6] - 0.5);
    for k in (0..5).chain(7..10) {
        assert_eq!(after[k], before[k], "coordinate {k} is not pushed");
    }
    live.advance_by(250).expect("steps");
    let s = live.snapshot();
    assert!(
        (s.mean_speed - s.cycle_speed).abs() < 0.2 && s.com[1] > 0.45,
        "hopping again 5 s after the push: speed {}, COM {}",
        s.mean_speed,
        s.com[1]
    );
}

#[test]
fn resets_are_the_seeded_recovery_starts_in_order() {
    let (gait, _) = offline();
    let mut live = session();
    let dist = StartDistribution::default();
    let draw = |i: usize| -> Vector<10> {
        let s = ht::recovery_start(&gait.hopper, &gait.cycle.states, &dist, i, 1).expect("draw");
        Vector::<10>::from_column_slice(&s.state)
    };
    live.advance_by(3).expect("steps");
    live.reset(LiveStart::Drawn(StartKind::Lying)).expect("reset");
    assert_eq!(live.state(), &draw(1));
    assert_eq!(live.snapshot().step, 0);
    live.reset(LiveStart::Drawn(StartKind::Lying)).expect("reset");
    assert_eq!(live.state(), &draw(4));
    live.reset(LiveStart::Drawn(StartKind::UpsideDown))
        .expect("reset");
    assert_eq!(live.state(), &draw(8));
    live.reset(LiveStart::Cycle).expect("reset");
    assert_eq!(live.state(), &gait.cycle.states[0]);
    // `recovery_starts` is these draws.
    let all = ht::recovery_starts(&gait.hopper, &gait.cycle.states, &dist, 9, 1).expect("draws");
    assert_eq!(Vector::<10>::from_column_slice(&all[8].state), draw(8));
}

#[test]
fn the_plant_and_the_planner_can_be_changed() {
    let (gait, _) = offline();
    let mut live = session();
    live.set_top_length(0.8).expect("plant");
    let s = live.snapshot();
    assert_eq!(s.top_length, 0.8);
    assert_eq!(s.nominal_top_length, 0.5);
    assert!(live.plant().total_mass() > gait.hopper.total_mass());
    // A plant from a configuration keeps its settings when the top length changes.
    let mut config = gait.hopper.config().clone();
    config.friction = 0.5;
    live.set_plant(config.clone()).expect("plant");
    live.set_top_length(0.7).expect("plant");
    assert_eq!(live.plant().config().friction, 0.5);
    assert_eq!(live.plant().segments()[2].length, 0.7);
    config.time_step = 0.01;
    let e = live.set_plant(config).expect_err("another time step");
    assert!(e.to_string().contains("time_step"), "{e}");
    assert_eq!(
        live.plant().segments()[2].length,
        0.7,
        "a refused plant changes nothing"
    );
    live.set_controller(Controller::Mpc).expect("controller");
    live.advance_by(3).expect("steps");
    let s = live.snapshot();
    assert_eq!(s.controller, Controller::Mpc);
    assert_eq!(s.plan.len(), 11);
    live.set_clock(Some(true), Some(0.25)).expect("clock");
    assert_eq!(live.status(), Status::Paused);
    assert_eq!(live.rate(), 0.25);
}

#[test]
fn bad_commands_name_their_field() {
    let mut live = session();
    let msg = |e: ihmpc::Error| e.to_string();
    assert!(msg(live.push([f64::NAN, 0.0]).unwrap_err()).contains("dvx"));
    assert!(msg(live.push([0.0, 100.0]).unwrap_err()).contains("dvz"));
    assert!(msg(live.set_top_length(-0.8).unwrap_err()).contains("top_length"));
    assert!(msg(live.set_top_length(f64::INFINITY).unwrap_err()).contains("top_length"));
    assert!(msg(live.set_clock(None, Some(0.0)).unwrap_err()).contains("rate"));
    assert!(msg(live.set_clock(None, Some(f64::NAN)).unwrap_err()).contains("rate"));
    assert!(msg(live.set_clock(None, Some(1e-300)).unwrap_err()).contains("rate"));
    assert!(msg(live.set_clock(Some(true), Some(-1.0)).unwrap_err()).contains("rate"));
    assert!(msg(live.advance_by(0).unwrap_err()).contains("`n`"));
    assert!(msg(LiveStart::parse("sideways").unwrap_err()).contains("start"));
    let (gait, fit) = offline();
    let zero = LiveOptions {
        horizon: 0,
        ..LiveOptions::default()
    };
    assert!(msg(HopperLive::new(gait.clone(), fit, zero).err().expect("horizon 0")).contains("horizon"));
    // Nothing was changed by the refused commands.
    assert_eq!(live.state(), &gait.cycle.states[0]);
    assert_eq!(live.status(), Status::Running);
    assert_eq!(live.rate(), 1.0);
    assert_eq!(live.plant().segments()[2].length, 0.5);
    // Pushes that would take the plant past the divergence guard are refused.
    let mut refused = None;
    for k in 0..100 {
        if let Err(e) = live.push([20.0, 0.0]) {
            refused = Some((k, msg(e)));
            break;
        }
    }
    let (k, e) = refused.expect("a push past the guard is refused");
    assert!(e.contains("dvx"), "{e}");
    assert!(k > 10 && live.state()[5] <= ht::DIVERGED_SPEED);
}

#[test]
fn a_reset_or_a_new_planner_shows_no_stale_plan() {
    let mut live = session();
    live.advance_by(5).expect("steps");
    assert_eq!(live.snapshot().plan.len(), 11);
    assert!(live.snapshot().phase.is_some());
    live.reset(LiveStart::Drawn(StartKind::Lying)).expect("reset");
    assert!(live.snapshot().plan.is_empty());
    assert_eq!(live.snapshot().phase, None);
    live.advance_by(1).expect("step");
    assert_eq!(live.snapshot().plan.len(), 11);
    // The terminal target is the nearest cycle point at the plan's end, for IHMPC only.
    let s = live.snapshot();
    let (gait, fit) = offline();
    let phase = s.phase.expect("a phase after a plan");
    let mut target = fit.value.states[phase];
    target[0] = s.plan[10][0][0];
    let expected = gait.hopper.points(&target);
    let got = s.terminal_target.expect("a terminal target");
    for (p, q) in got.iter().zip(&expected) {
        assert!((p[0] - q[0]).abs() < 1e-12 && (p[1] - q[1]).abs() < 1e-12);
    }
    live.set_controller(Controller::Mpc).expect("controller");
    assert!(live.snapshot().plan.is_empty());
    live.advance_by(1).expect("step");
    assert_eq!(
        live.snapshot().terminal_target,
        None,
        "plain MPC has no terminal cost"
    );
}

/// One request on a fresh connection: status, head (status line and headers) and body.
fn exchange(addr: std::net::SocketAddr, raw: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.write_all(raw.as_bytes()).expect("send");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("read");
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {text:?}"));
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (status, head.to_string(), body.to_string())
}

/// One request on a fresh connection: status and body.
fn request(addr: std::net::SocketAddr, raw: &str) -> (u16, String) {
    let (status, _, body) = exchange(addr, raw);
    (status, body)
}

/// `method target` with this server's own `Host`: status and the JSON body.
fn call(addr: std::net::SocketAddr, method: &str, target: &str) -> (u16, serde_json::Value) {
    let (status, body) = request(
        addr,
        &format!("{method} {target} HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
    );
    (status, serde_json::from_str(&body).expect("a JSON body"))
}

/// The `hold` metric (ms) of a `Server-Timing` header in `head`.
fn hold_ms(head: &str) -> Option<f64> {
    head.lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .strip_prefix("server-timing: hold;dur=")
                .map(str::to_string)
        })
        .and_then(|v| v.trim().parse().ok())
}

/// Run `body` against a server on a fresh session (its clock running if `realtime`), and stop
/// the server afterwards, also when `body` panics.
fn with_server<T>(realtime: bool, body: impl FnOnce(std::net::SocketAddr) -> T) -> T {
    struct StopOnDrop<'a>(&'a AtomicBool);
    impl Drop for StopOnDrop<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("address");
    let live = session();
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let server = scope.spawn(|| serve(&listener, live, realtime, None, &stop));
        let out = {
            let _stop = StopOnDrop(&stop);
            body(addr)
        };
        server.join().expect("server thread").expect("served");
        out
    })
}

#[test]
fn the_http_api_answers_as_documented() {
    with_server(false, |addr| {
        let (status, page) = request(addr, "GET / HTTP/1.1\r\n\r\n");
        assert_eq!(status, 200);
        assert!(page.contains("<canvas") && page.contains("/api/state"));

        let (status, s) = call(addr, "GET", "/api/state");
        assert_eq!(status, 200);
        assert_eq!(s["state"].as_array().map(|a| a.len()), Some(10));
        assert_eq!(s["status"], "running");
        assert_eq!(s["step"], 0, "without the clock nothing moves by itself");

        let (status, s) = call(addr, "POST", "/api/step?n=5");
        assert_eq!(status, 200);
        assert_eq!(s["step"], 5);
        let vx = s["state"][5].as_f64().expect("vx");
        let (status, s) = call(addr, "POST", "/api/push?dvx=1.5");
        assert_eq!(status, 200);
        assert_eq!(s["state"][5].as_f64(), Some(vx + 1.5));

        for (method, target, code, word) in [
            ("POST", "/api/push?dvx=nan", 400, "dvx"),
            ("POST", "/api/push?dvz=1", 400, "dvx"),
            ("POST", "/api/push?dvx=1&dvz=abc", 400, "dvz"),
            ("POST", "/api/reset?start=sideways", 400, "start"),
            ("POST", "/api/controller?name=pid", 400, "name"),
            ("POST", "/api/plant?top_length=-1", 400, "top_length"),
            ("POST", "/api/clock?paused=maybe", 400, "paused"),
            ("POST", "/api/clock?rate=1e9", 400, "rate"),
            ("POST", "/api/clock?rate=1e-300", 400, "rate"),
            ("POST", "/api/clock?pause=true", 400, "`pause`"),
            ("POST", "/api/clock", 400, "paused"),
            ("POST", "/api/push?dvx=0&dz=5", 400, "`dz`"),
            ("GET", "/api/state?verbose=1", 400, "`verbose`"),
            ("POST", "/api/step?n=-3", 400, "`n`"),
            ("POST", "/api/step?n=1&n=5000", 400, "`n`"),
            ("POST", "/api/push?dvx=1&dvz=0&dvx=2", 400, "`dvx`"),
            ("GET", "/api/push?dvx=1", 405, "GET"),
            ("GET", "/api/nothing", 404, "/api/nothing"),
        ] {
            let (status, body) = call(addr, method, target);
            assert_eq!(status, code, "{method} {target}: {body}");
            let err = body["error"].as_str().unwrap_or_default();
            assert!(err.contains(word), "{method} {target}: {err}");
        }
        let (status, body) = request(addr, "NONSENSE\r\n\r\n");
        assert_eq!(status, 400, "{body}");
        // HEAD is not served (the answer has no body to name it).
        let (status, _) = request(addr, &format!("HEAD /api/state HTTP/1.1\r\nHost: {addr}\r\n\r\n"));
        assert_eq!(status, 405);
        // A body is read and ignored.
        let (status, body) = request(
            addr,
            &format!("POST /api/clock?rate=1 HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 5\r\n\r\nhello"),
        );
        assert_eq!(status, 200, "{body}");
        // The refused commands changed nothing: five steps, one push.
        let (_, s) = call(addr, "GET", "/api/state");
        assert_eq!(s["step"], 5);
        assert_eq!(s["state"][5].as_f64(), Some(vx + 1.5));

        let (_, s) = call(addr, "POST", "/api/controller?name=mpc");
        assert_eq!(s["controller"], "mpc");
        let (_, s) = call(addr, "POST", "/api/plant?top_length=0.8");
        assert_eq!(s["top_length"], 0.8);
        assert_eq!(s["nominal_top_length"], 0.5);
        let (_, s) = call(addr, "POST", "/api/clock?paused=true&rate=0.5");
        assert_eq!(s["status"], "paused");
        assert_eq!(s["rate"], 0.5);
        let (_, s) = call(addr, "POST", "/api/reset?start=upside_down");
        assert_eq!(s["step"], 0);
        assert!(s["com"][1].as_f64().expect("COM height") > 0.3);
    });
}

#[test]
fn the_clock_runs_the_session_in_real_time() {
    with_server(true, |addr| {
        std::thread::sleep(std::time::Duration::from_millis(500));
        let (_, s) = call(addr, "GET", "/api/state");
        // About 25 steps in half a second; generous bounds for a loaded machine.
        let steps = s["step"].as_u64().expect("step");
        assert!((3..=40).contains(&steps), "{steps} steps in 0.5 s");
        let (_, s) = call(addr, "POST", "/api/clock?paused=true");
        let paused_at = s["step"].as_u64().expect("step");
        std::thread::sleep(std::time::Duration::from_millis(200));
        let (_, s) = call(addr, "GET", "/api/state");
        assert!(
            s["step"].as_u64().expect("step") <= paused_at + 1,
            "a paused clock stops"
        );
    });
}

#[test]
fn a_foreign_origin_or_host_is_refused_and_changes_nothing() {
    with_server(false, |addr| {
        let port = addr.port();
        for (headers, word) in [
            ("Origin: http://evil.example".to_string(), "`Origin`"),
            ("Origin: null".to_string(), "`Origin`"),
            (format!("Origin: https://127.0.0.1:{port}"), "`Origin`"),
            (format!("Origin: http://127.0.0.1:{}", port + 1), "`Origin`"),
            (
                format!("Origin: http://127.0.0.1:{port}\r\nOrigin: http://127.0.0.1:{port}"),
                "`Origin`",
            ),
        ] {
            let raw = format!(
                "POST /api/controller?name=mpc HTTP/1.1\r\nHost: {addr}\r\n{headers}\r\nContent-Type: text/plain\r\n\r\n"
            );
            let (status, body) = request(addr, &raw);
            assert!(status == 403 || status == 400, "{headers}: {status} {body}");
            assert!(body.contains(word), "{headers}: {body}");
        }
        // DNS rebinding: the page and the API under another name.
        for target in ["/", "/api/state", "/api/step?n=3"] {
            for host in ["evil.example", "evil.example:80", &format!("evil.example:{port}")] {
                let method = if target == "/api/step?n=3" { "POST" } else { "GET" };
                let (status, body) = request(
                    addr,
                    &format!("{method} {target} HTTP/1.1\r\nHost: {host}\r\n\r\n"),
                );
                assert_eq!(status, 403, "{host}{target}: {body}");
                assert!(body.contains("`Host`") && body.contains(host), "{body}");
            }
        }
        let (status, body) = request(
            addr,
            &format!("GET http://evil.example:{port}/api/state HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
        );
        assert_eq!(status, 403, "an absolute target names its host: {body}");
        let (_, s) = call(addr, "GET", "/api/state");
        assert_eq!(s["controller"], "ihmpc", "the refused requests changed nothing");
        assert_eq!(s["step"], 0);
    });
}

#[test]
fn this_servers_own_host_and_origin_are_accepted() {
    with_server(false, |addr| {
        let port = addr.port();
        let mut steps = 0;
        for (host, origin) in [
            (format!("127.0.0.1:{port}"), format!("http://127.0.0.1:{port}")),
            (format!("localhost:{port}"), format!("http://localhost:{port}")),
            (format!("LocalHost:{port}"), String::new()),
            (format!("[::1]:{port}"), format!("http://[::1]:{port}")),
        ] {
            let origin = if origin.is_empty() {
                String::new()
            } else {
                format!("Origin: {origin}\r\n")
            };
            let (status, body) = request(
                addr,
                &format!("POST /api/step?n=2 HTTP/1.1\r\nHost: {host}\r\n{origin}\r\n"),
            );
            assert_eq!(status, 200, "{host} {origin}: {body}");
            steps += 2;
            let s: serde_json::Value = serde_json::from_str(&body).expect("JSON");
            assert_eq!(s["step"], steps);
        }
        // No `Host` at all comes from no browser: answered.
        let (status, body) = request(addr, "GET /api/state HTTP/1.1\r\n\r\n");
        assert_eq!(status, 200, "{body}");
    });
    // The name the server was told to listen on counts too.
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("address");
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let server = scope.spawn(|| serve(&listener, session(), false, Some("My-Box.Local"), &stop));
        let raw = format!(
            "GET /api/state HTTP/1.1\r\nHost: my-box.local:{}\r\n\r\n",
            addr.port()
        );
        let (status, body) = request(addr, &raw);
        let (foreign, _) = request(addr, "GET /api/state HTTP/1.1\r\nHost: other-box.local\r\n\r\n");
        stop.store(true, Ordering::Relaxed);
        server.join().expect("server thread").expect("served");
        assert_eq!(status, 200, "{body}");
        assert_eq!(foreign, 403);
    });
}

/// The longest `GET /api/state` while a long `POST /api/step` runs: the session is handed on
/// between slices, so the state answers at once and shows the steps as they are taken.
#[test]
fn a_long_step_call_does_not_block_the_state() {
    use std::time::{Duration, Instant};
    /// Ends the polling however the step call ends.
    struct Done<'a>(&'a AtomicBool);
    impl Drop for Done<'_> {
        fn drop(&mut self) {
            self.0.store(false, Ordering::Relaxed);
        }
    }
    with_server(false, |addr| {
        // A call of about 1.5 s here (at most 5000 steps): a server that held the session for
        // the whole call would keep the state waiting that long.
        let t = Instant::now();
        assert_eq!(call(addr, "POST", "/api/step?n=50").0, 200);
        let n = (1.5 / (t.elapsed().as_secs_f64() / 50.0)).clamp(200.0, 5000.0) as u64;
        let running = AtomicBool::new(true);
        let (stepped, polls) = std::thread::scope(|scope| {
            let stepper = scope.spawn(|| {
                let _done = Done(&running);
                let t = Instant::now();
                let out = exchange(
                    addr,
                    &format!("POST /api/step?n={n} HTTP/1.1\r\nHost: {addr}\r\n\r\n"),
                );
                (out, t.elapsed())
            });
            // Every poll that starts before the step call has ended counts.
            let mut polls = Vec::new();
            while running.load(Ordering::Relaxed) {
                let t = Instant::now();
                let (status, s) = call(addr, "GET", "/api/state");
                polls.push((status, s["step"].as_u64().unwrap_or(0), t.elapsed()));
            }
            (stepper.join().expect("stepper"), polls)
        });
        let ((status, head, body), took) = stepped;
        assert_eq!(status, 200, "{body}");
        let s: serde_json::Value = serde_json::from_str(&body).expect("JSON");
        assert_eq!(s["step"], 50 + n);
        let hold = hold_ms(&head).expect("a Server-Timing hold");
        assert!(
            hold < 250.0,
            "the step call held the session {hold} ms at a time ({took:?} in all)"
        );
        assert!(
            polls.len() >= 3,
            "only {} polls during a {took:?} step call",
            polls.len()
        );
        assert!(polls.iter().all(|p| p.0 == 200));
        let longest = polls.iter().map(|p| p.2).max().expect("polls");
        assert!(
            longest < Duration::from_millis(500),
            "a state request took {longest:?} during a {took:?} step call of {n} steps"
        );
        assert!(
            polls.iter().any(|p| p.1 > 50 && p.1 < 50 + n),
            "the state shows the steps as they are taken"
        );
    });
}

/// More idle or slow connections than a thread-per-slot server would keep: a normal request
/// is still answered at once, and the server drops the stalled ones after its deadline.
#[test]
fn idle_and_slow_connections_do_not_stop_a_normal_request() {
    use std::time::{Duration, Instant};
    with_server(true, |addr| {
        let mut idle: Vec<TcpStream> = (0..150)
            .map(|k| {
                let mut c = TcpStream::connect(addr).expect("connect");
                if k % 2 == 0 {
                    // A slow client: the start of a request, the rest never sent.
                    c.write_all(b"GET /api/state HTTP/1.1\r\nX-Slow: a")
                        .expect("send");
                }
                c
            })
            .collect();
        let t = Instant::now();
        for _ in 0..20 {
            let (status, s) = call(addr, "GET", "/api/state");
            assert_eq!(status, 200, "{s}");
        }
        let (status, _) = call(addr, "POST", "/api/push?dvx=0.1");
        assert_eq!(status, 200);
        assert!(
            t.elapsed() < Duration::from_secs(3),
            "21 requests took {:?}",
            t.elapsed()
        );
        // The stalled connections are closed by the server (after 5 s), not kept.
        let end = Instant::now() + Duration::from_secs(20);
        for c in &mut idle {
            c.set_read_timeout(Some(
                end.saturating_duration_since(Instant::now())
                    .max(Duration::from_millis(1)),
            ))
            .expect("timeout");
            let mut buf = Vec::new();
            // An end of stream or a reset: closed; a timeout: still open.
            let open = c.read_to_end(&mut buf).is_err_and(|e| {
                matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                )
            });
            assert!(!open, "a stalled connection still open after {:?}", t.elapsed());
        }
    });
}

/// The browser for [`the_page_runs_in_a_headless_browser`]: `IHMPC_CHROMIUM`, or Debian's
/// `/usr/bin/chromium`.
fn chromium() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("IHMPC_CHROMIUM")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| "/usr/bin/chromium".into());
    path.exists().then_some(path)
}

/// The page's script runs in a real browser: it polls the API, draws frames and shows the
/// state, with no script error. Needs Chromium; with `IHMPC_BROWSER_TEST=1` (set by CI, which
/// installs it) a missing browser fails the test, otherwise the test says it was skipped.
#[test]
fn the_page_runs_in_a_headless_browser() {
    let required = std::env::var("IHMPC_BROWSER_TEST").is_ok_and(|v| v == "1");
    let Some(browser) = chromium() else {
        assert!(
            !required,
            "IHMPC_BROWSER_TEST=1 but no Chromium at /usr/bin/chromium or IHMPC_CHROMIUM"
        );
        eprintln!("skipped: no Chromium (set IHMPC_CHROMIUM or install Debian's chromium)");
        return;
    };
    let profile = std::env::temp_dir().join(format!("ihmpc-chromium-{}", std::process::id()));
    let dom = with_server(true, |addr| {
        let out = std::process::Command::new(&browser)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--virtual-time-budget=3000",
                "--dump-dom",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(format!("http://{addr}/"))
            .output()
            .expect("run chromium");
        assert!(
            out.status.success(),
            "chromium: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    });
    let _ = std::fs::remove_dir_all(&profile);
    let frames: usize = dom
        .split("data-frames=\"")
        .nth(1)
        .and_then(|r| r.split('"').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame counter on the canvas: {dom}"));
    assert!(frames >= 2, "{frames} frames drawn");
    let cell = |id: &str| -> String {
        let tag = format!("id=\"{id}\"");
        dom.split(&tag)
            .nth(1)
            .and_then(|r| r.split_once('>'))
            .and_then(|(_, r)| r.split('<').next())
            .unwrap_or_default()
            .to_string()
    };
    assert_eq!(cell("error"), "", "the page shows an error");
    assert_eq!(cell("status"), "running");
    assert!(cell("time").ends_with(" s"), "time: {:?}", cell("time"));
    assert!(cell("mspeed").ends_with(" m/s"), "speed: {:?}", cell("mspeed"));
    assert!(cell("plan").contains(" ms, "), "plan: {:?}", cell("plan"));
}
