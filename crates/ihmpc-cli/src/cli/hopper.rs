//! `ihmpc hopper ...`: the planar hopper of paper §VII-B as a scriptable tool (JSON in, JSON
//! out).

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use ihmpc::model::{Dynamics, Vector};
use ihmpc_paper::systems::hopper::{Hopper, HopperConfig, NU, NX, TorqueLimit, Trajectory};
use serde_json::json;
use std::io::{BufRead, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The hopper: model description, simulation steps, benchmark and figures.
#[derive(Args, Debug)]
pub struct HopperArgs {
    #[command(subcommand)]
    command: Option<HopperCommand>,
    /// Output folder of the whole hopper pipeline (limit cycle, value function, IHMPC,
    /// recovery, pushes, model error, plain MPC; summary.json, run.json and figures); replaced
    /// whole at the end of the run, left as it was if the run fails or is interrupted.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    pipeline: PipelineArgs,
}

/// Options of the whole pipeline (`ihmpc hopper --out DIR`).
#[derive(Args, Debug)]
struct PipelineArgs {
    /// JSON file with pipeline settings (any subset of the fields of
    /// `ihmpc_paper::experiments::hopper_pipeline::PipelineConfig`); the options below override it.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Number of recovery starts.
    #[arg(long)]
    trials: Option<usize>,
    /// Seed of the recovery starts and pushes.
    #[arg(long)]
    seed: Option<u64>,
    /// Planning horizon (steps).
    #[arg(long)]
    horizon: Option<usize>,
    #[command(flatten)]
    task: TaskArgs,
    /// Skip the filmstrips and animations.
    #[arg(long)]
    no_figures: bool,
    /// Hide progress bars.
    #[arg(long)]
    quiet: bool,
    /// Warm-start every step from the shifted plan only (the paper's MPC).
    #[arg(long)]
    no_restarts: bool,
}

#[derive(Subcommand, Debug)]
enum HopperCommand {
    /// Print the full model (segments, contact, time step, state layout).
    Model(ModelArgs),
    /// Step the dynamics: JSON lines `{"state": [10], "control": [2]}` on stdin (no other keys,
    /// each at most 1 MiB), one `{"next_state": [10]}` line per input on stdout.
    Step(StepArgs),
    /// Draw a trajectory file: filmstrip PNG and SVG, animated GIF.
    Draw(DrawArgs),
    /// Run a controller from a given initial state, or from each of many: trajectory, outcome
    /// and figures.
    Run(RunArgs),
    /// Compute the offline stage (limit cycle and value models) once and save it for
    /// `hopper run --offline FILE`.
    Offline(OfflineArgs),
    /// Live view in the browser: IHMPC drives the hopper in real time; push it, throw it
    /// upside down, switch to plain MPC, lengthen the plant's top segment.
    Live(LiveArgs),
}

#[derive(Args, Debug)]
struct LiveArgs {
    /// Address to listen on (local only by default).
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port (0: any free port; the address is printed).
    #[arg(long, default_value_t = 8000)]
    port: u16,
    /// Planning horizon (steps).
    #[arg(long, default_value_t = 10)]
    horizon: usize,
    /// Seed of the drawn starts (perturbed, lying, upside down).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// TOML model of the plant (defaults: the paper's hopper); the planner keeps the nominal
    /// model.
    #[arg(long)]
    plant_config: Option<PathBuf>,
    /// Start with the clock paused (advance with the page's step button or `POST /api/step`).
    #[arg(long)]
    paused: bool,
    /// Stop serving after this many seconds of wall-clock time (default: until interrupted).
    #[arg(long)]
    exit_after: Option<f64>,
    /// Warm-start every step from the shifted plan only (the paper's MPC).
    #[arg(long)]
    no_restarts: bool,
    #[command(flatten)]
    task: TaskArgs,
}

/// The planner of `ihmpc hopper run`.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum ControllerArg {
    /// IHMPC: the value models around the limit cycle as terminal cost.
    Ihmpc,
    /// Plain MPC: no terminal cost.
    Mpc,
}

#[derive(Args, Debug)]
struct OfflineArgs {
    /// Output file (JSON, format `ihmpc-hopper-offline-1`): the limit cycle, the value models,
    /// and the settings and model they were made for; written atomically.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    task: TaskArgs,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Initial state: JSON `{"state": [10 numbers]}` (layout of `ihmpc hopper model`); or JSON
    /// lines, one such object per line (a `.jsonl` file, or any file of more than one), for one
    /// run per start (at most 10,000 starts, lines of at most 64 KiB, 16 MiB in all).
    #[arg(long)]
    init: PathBuf,
    /// The offline stage saved by `ihmpc hopper offline` (instead of computing it); it must
    /// have been made with this run's --target-speed, --gait-speed and --torque-limit.
    #[arg(long)]
    offline: Option<PathBuf>,
    /// TOML model of the plant (defaults: the paper's hopper); the planner keeps the nominal
    /// model.
    #[arg(long)]
    plant_config: Option<PathBuf>,
    /// The planner.
    #[arg(long, value_enum, default_value_t = ControllerArg::Ihmpc)]
    controller: ControllerArg,
    /// Simulated time (s).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Planning horizon (steps).
    #[arg(long, default_value_t = 10)]
    horizon: usize,
    /// Output folder (trajectory.json, outcome.json, filmstrip.png/.svg, animation.gif,
    /// run.json; for many starts summary.json and one such folder per start); replaced whole at
    /// the end of the run, left as it was if the run fails or is interrupted.
    #[arg(long)]
    out: PathBuf,
    /// Skip the filmstrip and animation.
    #[arg(long)]
    no_figures: bool,
    /// Use every n-th state in the GIF.
    #[arg(long, default_value_t = 2)]
    gif_stride: usize,
    /// Warm-start every step from the shifted plan only (the paper's MPC), instead of the
    /// cheapest of it and two guesses from the cycle.
    #[arg(long)]
    no_restarts: bool,
    #[command(flatten)]
    task: TaskArgs,
}

/// The task's speed and the planners' torque bound, shared by the pipeline and `run`.
#[derive(Args, Debug)]
struct TaskArgs {
    /// Fix the target speed `v*` of the task cost (m/s) for the cycle and the planner instead of
    /// calibrating it to the gait speed; 1 is the paper's cost as written, whose optimal gait on
    /// this model hops at 0.71 m/s.
    #[arg(long, conflicts_with = "gait_speed")]
    target_speed: Option<f64>,
    /// Mean speed of the gait (m/s; default 1, the paper's task): the cost's target speed is
    /// calibrated so that the optimal gait hops at it.
    #[arg(long)]
    gait_speed: Option<f64>,
    /// Limit both hinge torques to +-T N m, in the planners' model (their box QP) and in the
    /// plant; `unlimited` for the paper's unbounded torques (default: 200).
    #[arg(long, value_parser = parse_torque_limit)]
    torque_limit: Option<TorqueLimit>,
}

fn parse_torque_limit(text: &str) -> std::result::Result<TorqueLimit, String> {
    TorqueLimit::parse(text).map_err(|e| e.to_string())
}

impl TaskArgs {
    /// `--target-speed` fixes the cost's target (no calibration); `--gait-speed` sets the speed
    /// the calibration aims at.
    fn apply(&self, gait: &mut ihmpc_paper::experiments::hopper::GaitConfig) {
        if let Some(t) = self.torque_limit {
            gait.hopper.torque_limit = t;
        }
        if let Some(v) = self.target_speed {
            gait.target_speed = v;
            gait.gait_speed = None;
        }
        if let Some(v) = self.gait_speed {
            gait.gait_speed = Some(v);
        }
    }
}

/// Where the model comes from.
#[derive(Args, Debug, Clone)]
pub struct ModelSource {
    /// TOML configuration file (defaults: the paper's hopper).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the top (upper-leg) segment's length (m).
    #[arg(long)]
    top_length: Option<f64>,
}

impl ModelSource {
    fn config(&self) -> Result<HopperConfig> {
        let mut cfg = match &self.config {
            Some(p) => HopperConfig::from_file(p)?,
            None => HopperConfig::default(),
        };
        if let Some(t) = self.top_length {
            cfg.top_length = Some(t);
            cfg.validate().context("--top-length")?;
        }
        Ok(cfg)
    }

    fn hopper(&self) -> Result<Hopper> {
        Ok(Hopper::new(self.config()?)?)
    }
}

#[derive(Args, Debug)]
struct ModelArgs {
    #[command(flatten)]
    source: ModelSource,
    /// Print JSON (the only format).
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct StepArgs {
    #[command(flatten)]
    source: ModelSource,
    /// Simulate without the ground (ballistic flight).
    #[arg(long)]
    no_contact: bool,
    /// Also print each step's mechanical energy before and after (J), the work of the hinge
    /// torques (J), whether the ground took part, and the ground impulse on each end sphere
    /// (N s, normal and tangential).
    #[arg(long)]
    report: bool,
}

/// Longest input line of `ihmpc hopper step` (bytes, without its newline): 1 MiB, a thousand
/// times a step line; a longer line is refused after reading at most this much of it.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// One input line of `ihmpc hopper step`: exactly these keys, each once.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct StepLine {
    state: serde_json::Value,
    control: serde_json::Value,
}

/// Options of the hopper benchmark (`ihmpc bench hopper`).
#[derive(Args, Debug)]
pub struct HopperBenchArgs {
    #[command(flatten)]
    source: ModelSource,
    /// Timed repeats (each the median of a block of calls).
    #[arg(long, default_value_t = 200)]
    repeats: usize,
    /// Calls per timed block.
    #[arg(long, default_value_t = 200)]
    block: usize,
    /// Untimed warm-up calls.
    #[arg(long, default_value_t = 2000)]
    warmup: usize,
    /// Also time MuJoCo on the same chain and states with this Python interpreter (which must
    /// have the `mujoco` package), running `--mujoco-script`, and report the ratios to MuJoCo
    /// doing the 20 ms as ten 2 ms steps.
    #[arg(long)]
    mujoco: Option<PathBuf>,
    /// The MuJoCo timing script (run from the repository root by default).
    #[arg(long, default_value = "bench/mujoco/bench_hopper.py")]
    mujoco_script: PathBuf,
}

#[derive(Args, Debug)]
struct DrawArgs {
    /// Trajectory JSON file (format of `ihmpc_paper::systems::hopper::Trajectory`).
    #[arg(long)]
    trajectory: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Model configuration (used when the trajectory carries none).
    #[command(flatten)]
    source: ModelSource,
    /// Number of poses in the filmstrip.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Use every n-th state in the GIF.
    #[arg(long, default_value_t = 1)]
    gif_stride: usize,
}

/// Run `ihmpc hopper ...`.
pub fn run(args: HopperArgs) -> Result<()> {
    match args.command {
        Some(HopperCommand::Model(a)) => model(&a),
        Some(HopperCommand::Step(a)) => step(&a),
        Some(HopperCommand::Draw(a)) => draw(&a),
        Some(HopperCommand::Run(a)) => run_one(&a),
        Some(HopperCommand::Offline(a)) => offline(&a),
        Some(HopperCommand::Live(a)) => live(&a),
        None => match args.out {
            Some(out) => pipeline(&args.pipeline, &out),
            None => bail!(
                "missing --out DIR or a subcommand: one of model, step, draw, run, offline, live (see `ihmpc hopper --help`)"
            ),
        },
    }
}

fn model(a: &ModelArgs) -> Result<()> {
    let h = a.source.hopper()?;
    println!("{}", serde_json::to_string_pretty(&h.describe())?);
    Ok(())
}

fn parse_vec<const N: usize>(v: &serde_json::Value, key: &str) -> Result<Vector<N>> {
    vector_of(v.get(key).ok_or_else(|| anyhow!("missing key `{key}`"))?, key)
}

/// The value of `key` as a vector of `N` finite numbers.
fn vector_of<const N: usize>(value: &serde_json::Value, key: &str) -> Result<Vector<N>> {
    let arr = value
        .as_array()
        .ok_or_else(|| anyhow!("`{key}` must be an array of {N} numbers"))?;
    if arr.len() != N {
        bail!("`{key}` must have {N} numbers, got {}", arr.len());
    }
    let mut out = Vector::<N>::zeros();
    for (i, e) in arr.iter().enumerate() {
        let x = e
            .as_f64()
            .ok_or_else(|| anyhow!("`{key}[{i}]` is not a number"))?;
        if !x.is_finite() {
            bail!("`{key}[{i}]` is not finite");
        }
        out[i] = x;
    }
    Ok(out)
}

fn step(a: &StepArgs) -> Result<()> {
    let mut h = a.source.hopper()?;
    if a.no_contact {
        h = h.without_contact();
    }
    let stdin = std::io::stdin();
    let mut input = stdin.lock();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut buf = Vec::new();
    for lineno in 1.. {
        let Some(line) = read_line(&mut input, &mut buf)
            .context("reading stdin")
            .with_context(|| format!("stdin line {lineno}"))?
        else {
            break;
        };
        if line.trim().is_empty() {
            continue;
        }
        let parsed = (|| -> Result<(Vector<NX>, Vector<NU>)> {
            let v: serde_json::Value = serde_json::from_str(line).context("invalid JSON")?;
            if !v.is_object() {
                bail!("expected an object {{\"state\": [...], \"control\": [...]}}");
            }
            // Parsed again into the strict form: unknown, missing and duplicate keys refused.
            let l: StepLine = serde_json::from_str(line)?;
            Ok((
                vector_of::<NX>(&l.state, "state")?,
                vector_of::<NU>(&l.control, "control")?,
            ))
        })();
        let (x, u) = parsed.with_context(|| format!("stdin line {lineno}"))?;
        h.check_state(&x, "state")
            .with_context(|| format!("stdin line {lineno}"))?;
        let report = h.step_report(&x, &u);
        let next = report.next;
        if !next.iter().all(|v| v.is_finite()) {
            bail!("stdin line {lineno}: the step produced a non-finite state");
        }
        let line = if a.report {
            h.report_json(&x, &u, &report)
        } else {
            json!({ "next_state": next.iter().copied().collect::<Vec<f64>>() })
        };
        writeln!(out, "{line}")?;
        out.flush()?;
    }
    Ok(())
}

/// The next line of `input` into `buf` without its line ending, `None` at the end of the
/// input; an error for a line longer than [`MAX_LINE_BYTES`] (read no further than that) or
/// not UTF-8.
fn read_line<'b>(input: &mut impl BufRead, buf: &'b mut Vec<u8>) -> Result<Option<&'b str>> {
    buf.clear();
    let n = std::io::Read::take(&mut *input, MAX_LINE_BYTES as u64 + 1).read_until(b'\n', buf)?;
    if n == 0 {
        return Ok(None);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
    } else if buf.len() > MAX_LINE_BYTES {
        bail!("line longer than {MAX_LINE_BYTES} bytes");
    }
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    Ok(Some(std::str::from_utf8(buf).context("not UTF-8")?))
}

/// The benchmark state: mid-stance, foot sphere on the ground and moving forward and down,
/// legs bent, so that the two lower spheres' contact rows are in the solve.
pub fn bench_state() -> Vector<NX> {
    Vector::<NX>::from_column_slice(&[0.0, 0.068, 0.25, -0.5, 0.45, 0.6, -0.4, -0.8, 1.2, -0.5])
}

fn median_per_call(mut f: impl FnMut(), a: &HopperBenchArgs) -> (f64, f64, f64) {
    for _ in 0..a.warmup {
        f();
    }
    let mut per = Vec::with_capacity(a.repeats);
    for _ in 0..a.repeats.max(1) {
        let t0 = Instant::now();
        for _ in 0..a.block.max(1) {
            f();
        }
        per.push(t0.elapsed().as_secs_f64() / a.block.max(1) as f64);
    }
    let q = |p: f64| ihmpc::controller::closed_loop::quantile(&per, p);
    (q(0.5), q(0.1), q(0.9))
}

/// The second benchmark state: lying on the ground at rest, every end sphere in contact (the
/// largest contact problem, 12 rows).
pub fn bench_state_lying() -> Vector<NX> {
    Vector::<NX>::from_column_slice(&[0.0, 0.0839, 1.5684, 0.0205, 0.0040, 0.0, 0.0, 0.0, 0.0, 0.0])
}

struct Timing {
    step: (f64, f64, f64),
    jac: (f64, f64, f64),
    in_contact: Vec<usize>,
    iterations: usize,
}

fn time_state(h: &Hopper, x: &Vector<NX>, u: &Vector<NU>, a: &HopperBenchArgs) -> Result<Timing> {
    let report = h.step_report(x, u);
    let in_contact: Vec<usize> = report
        .impulses
        .iter()
        .enumerate()
        .filter(|(_, c)| c.normal > 1e-6)
        .map(|(i, _)| i)
        .collect();
    if in_contact.is_empty() {
        bail!("benchmark state is not in ground contact for this model");
    }
    let step = median_per_call(
        || {
            std::hint::black_box(h.step(std::hint::black_box(x), std::hint::black_box(u)));
        },
        a,
    );
    let jac = median_per_call(
        || {
            std::hint::black_box(h.linearize(std::hint::black_box(x), std::hint::black_box(u)));
        },
        a,
    );
    Ok(Timing {
        step,
        jac,
        in_contact,
        iterations: report.iterations,
    })
}

/// Run the hopper benchmark: median wall time of one `step` and of one `linearize` (`f_x`
/// and `f_u` together, including the step) over `repeats` blocks after warm-up, on one thread,
/// in ground contact ([`bench_state`]; [`bench_state_lying`] reported alongside).
pub fn bench(a: &HopperBenchArgs) -> Result<()> {
    let h = a.source.hopper()?;
    let x = bench_state();
    let u = Vector::<NU>::new(10.0, -5.0);
    let t = time_state(&h, &x, &u, a)?;
    let xl = bench_state_lying();
    let ul = Vector::<NU>::zeros();
    let tl = time_state(&h, &xl, &ul, a)?;
    let mut v = json!({
        "benchmark": "hopper",
        "step_seconds": t.step.0,
        "step_seconds_p10_p90": [t.step.1, t.step.2],
        "jacobian_seconds": t.jac.0,
        "jacobian_seconds_p10_p90": [t.jac.1, t.jac.2],
        "jacobian_includes": "next state, f_x and f_u (exact)",
        "state": x.iter().copied().collect::<Vec<f64>>(),
        "control": [u[0], u[1]],
        "state_description": "mid-stance: foot's lower sphere 2 mm into the ground moving at (0.6, -0.4) m/s, legs bent",
        "spheres_in_contact": t.in_contact,
        "newton_iterations": t.iterations,
        "lying": {
            "step_seconds": tl.step.0,
            "jacobian_seconds": tl.jac.0,
            "state": xl.iter().copied().collect::<Vec<f64>>(),
            "control": [0.0, 0.0],
            "state_description": "lying at rest on the ground, all six end spheres in the contact solve",
            "spheres_in_contact": tl.in_contact,
            "newton_iterations": tl.iterations,
        },
        "time_step_s": h.time_step(),
        "substeps": h.config().substeps,
        "integrator": h.config().integrator,
        "contact_time_constant_s": h.config().contact_time_constant,
        "sigma": h.config().sigma,
        "repeats": a.repeats,
        "block": a.block,
        "warmup": a.warmup,
        "threads": 1,
    });
    if let Some(python) = &a.mujoco {
        let out = std::process::Command::new(python)
            .arg(&a.mujoco_script)
            .args([
                "--repeats",
                &a.repeats.to_string(),
                "--block",
                &a.block.to_string(),
            ])
            .args(["--warmup", &a.warmup.to_string()])
            .output()
            .with_context(|| {
                format!(
                    "--mujoco: running {} {}",
                    python.display(),
                    a.mujoco_script.display()
                )
            })?;
        if !out.status.success() {
            bail!(
                "--mujoco: {} failed: {}",
                a.mujoco_script.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        let mj: serde_json::Value = serde_json::from_slice(&out.stdout)
            .with_context(|| format!("--mujoco: {} did not print JSON", a.mujoco_script.display()))?;
        let fine = &mj["ten_2ms_steps"];
        let ratio = |ours: f64, theirs: &serde_json::Value| theirs.as_f64().map(|t| ours / t);
        v["mujoco"] = mj.clone();
        v["ratio_to_mujoco_ten_2ms_steps"] = json!({
            "step": ratio(t.step.0, &fine["steps_seconds"]),
            "jacobian": ratio(t.jac.0, &fine["jacobian_seconds"]),
        });
    }
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

fn draw(a: &DrawArgs) -> Result<()> {
    check_gif_stride(a.gif_stride)?;
    let traj = Trajectory::from_file(&a.trajectory)?;
    let cfg = match &traj.config {
        Some(c) => c.clone(),
        None => a.source.config()?,
    };
    let h = Hopper::new(cfg)?;
    let states = traj.state_vectors();
    let figs = ihmpc_paper::plot::hopper::draw_trajectory(
        &h,
        &states,
        traj.time_step,
        &a.out,
        a.frames,
        a.gif_stride,
    )?;
    println!(
        "{}",
        json!({"png": figs.png, "svg": figs.svg, "gif": figs.gif, "states": states.len()})
    );
    Ok(())
}

fn pipeline(a: &PipelineArgs, out: &std::path::Path) -> Result<()> {
    use ihmpc_paper::experiments::hopper_pipeline::{self as hp, PipelineConfig};
    let mut config: PipelineConfig = match &a.settings {
        Some(p) => {
            let text = ihmpc::io::read_to_string(p)?;
            PipelineConfig::from_json(&text)
                .with_context(|| format!("{}: invalid pipeline settings", p.display()))?
        }
        None => PipelineConfig::default(),
    };
    if let Some(t) = a.trials {
        config.recovery_trials = t;
    }
    if let Some(s) = a.seed {
        config.seed = s;
    }
    if let Some(h) = a.horizon {
        config.horizon = h;
    }
    a.task.apply(&mut config.gait);
    config.figures &= !a.no_figures;
    config.restart_every_step &= !a.no_restarts;
    config.progress &= !a.quiet;
    config.validate().context("invalid pipeline settings")?;
    let s = hp::run(&config, out, &super::new_run()).context("hopper pipeline failed")?;
    let brief = json!({
        "cycle": {"mean_speed": s.cycle.mean_speed, "average_cost": s.cycle.average_cost,
                  "max_dynamics_residual": s.cycle.max_dynamics_residual,
                  "speed_calibrated": s.cycle.speed_calibrated},
        "offline_seconds": s.offline_seconds,
        "ihmpc": {"mean_speed": s.ihmpc.mean_speed, "mpc_step_seconds_median": s.ihmpc.mpc_step_seconds_median,
                  "mean_iterations": s.ihmpc.mean_iterations, "success": s.ihmpc.outcome.success},
        "recovery": {"horizon": s.recovery.horizon, "trials": s.recovery.trials, "success_rate": s.recovery.success_rate,
                     "by_kind": s.recovery.by_kind,
                     "other_horizons": s.recovery.other_horizons.iter()
                         .map(|(h, r)| (h.clone(), r.all.clone())).collect::<std::collections::BTreeMap<_, _>>()},
        "pushes": s.pushes,
        "model_error": {"success": s.model_error.success, "strict_success": s.model_error.strict_success,
                        "mean_speed": s.model_error.mean_speed,
                        "recovery": s.model_error.recovery, "recovery_strict": s.model_error.recovery_strict,
                        "sweep": s.model_error.sweep},
        "plain_mpc": {"success_rate": s.plain_mpc.success_rate, "ihmpc_success_rate": s.plain_mpc.ihmpc_success_rate,
                      "shortest_horizon_that_hops": s.plain_mpc.shortest_horizon_that_hops},
        "seconds": s.seconds,
        "run": {"id": s.run.id, "version": s.run.version},
    });
    println!("{}", serde_json::to_string_pretty(&brief)?);
    println!("wrote {}", out.display());
    Ok(())
}

/// Largest `--init` file of `ihmpc hopper run` (bytes): 16 MiB, some 60,000 start lines.
pub const MAX_INIT_BYTES: u64 = 16 << 20;

/// Longest line of a JSON-lines `--init` file (bytes, without its newline): 64 KiB, some 200
/// times a start line.
pub const MAX_INIT_LINE_BYTES: usize = 64 << 10;

/// The names at the top of a `hopper run` folder (besides `run.json`).
const RUN_OUTPUTS: [&str; 5] = [
    "trajectory.json",
    "outcome.json",
    "filmstrip.png",
    "filmstrip.svg",
    "animation.gif",
];

/// The starts of `hopper run --init FILE`.
struct Starts {
    /// JSON lines: one run per start, each in a folder of its own.
    many: bool,
    /// Each start with its line in the file (1 for the single-start form).
    states: Vec<(usize, Vector<NX>)>,
}

/// The state of a start object `{"state": [10 numbers]}`.
fn start_of(v: &serde_json::Value) -> Result<Vector<NX>> {
    if !v.is_object() {
        bail!("expected an object {{\"state\": [10 numbers]}}");
    }
    parse_vec::<NX>(v, "state")
}

/// Read `--init FILE`: one start object (the whole file), or JSON lines of them (a `.jsonl`
/// file, or one that is not a single JSON value), bounded in size, line length and number of
/// starts; errors name the file and the line.
fn read_starts(path: &Path) -> Result<Starts> {
    use ihmpc_paper::experiments::hopper_trials::MAX_TRIALS;
    let name = path.display();
    let file = std::fs::File::open(path).with_context(|| format!("cannot read {name}"))?;
    let mut bytes = Vec::new();
    file.take(MAX_INIT_BYTES + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("cannot read {name}"))?;
    if bytes.len() as u64 > MAX_INIT_BYTES {
        bail!("{name}: larger than {MAX_INIT_BYTES} bytes");
    }
    let text = String::from_utf8(bytes).map_err(|_| anyhow!("{name}: not UTF-8"))?;
    let jsonl = path.extension().is_some_and(|e| e == "jsonl");
    if !jsonl && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
        let x = start_of(&v).with_context(|| name.to_string())?;
        return Ok(Starts {
            many: false,
            states: vec![(1, x)],
        });
    }
    let mut states = Vec::new();
    for (i, line) in text.split('\n').enumerate() {
        let lineno = i + 1;
        let line = line.strip_suffix('\r').unwrap_or(line);
        if line.len() > MAX_INIT_LINE_BYTES {
            bail!("{name} line {lineno}: longer than {MAX_INIT_LINE_BYTES} bytes");
        }
        if line.trim().is_empty() {
            continue;
        }
        if states.len() == MAX_TRIALS {
            bail!("{name} line {lineno}: more than {MAX_TRIALS} starts");
        }
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("{name} line {lineno}: invalid JSON"))?;
        let x = start_of(&v).with_context(|| format!("{name} line {lineno}"))?;
        states.push((lineno, x));
    }
    if states.is_empty() {
        bail!("{name}: no start: expected {{\"state\": [10 numbers]}}, or one such object per line");
    }
    Ok(Starts { many: true, states })
}

/// The gait settings of `hopper run` and `hopper offline`: the defaults with the task options.
fn gait_config(task: &TaskArgs) -> Result<ihmpc_paper::experiments::hopper::GaitConfig> {
    let mut gait = ihmpc_paper::experiments::hopper::GaitConfig::default();
    task.apply(&mut gait);
    gait.validate().context("invalid task options")?;
    Ok(gait)
}

fn offline(a: &OfflineArgs) -> Result<()> {
    use ihmpc_paper::experiments::hopper_pipeline::{self as hp, PipelineConfig, SavedOffline};
    let config = PipelineConfig {
        gait: gait_config(&a.task)?,
        ..PipelineConfig::default()
    };
    config.validate().context("invalid task options")?;
    // The output checked before the work: a file name in a writable folder.
    let out = &a.out;
    if out.file_name().is_none() || out.is_dir() {
        bail!(
            "--out {}: must be the path of a file, not a folder",
            out.display()
        );
    }
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    ihmpc::io::writable_dir(parent).with_context(|| format!("--out {}", out.display()))?;
    let (gait, fit) = hp::offline(&config.gait).context("offline stages failed")?;
    SavedOffline::new(&config, &gait, &fit)
        .save(out)
        .with_context(|| format!("--out {}", out.display()))?;
    let brief = json!({
        "out": out.display().to_string(),
        "format": format!("{}-{}", hp::OFFLINE_FORMAT_NAME, hp::OFFLINE_FORMAT_VERSION),
        "cycle": {"mean_speed": gait.summary.mean_speed, "average_cost": gait.summary.average_cost,
                  "period_steps": gait.cycle.len(), "target_speed": gait.cost.target_speed,
                  "speed_calibrated": gait.speed_calibrated},
        "seconds": {"cycle": gait.seconds, "value": fit.backward_seconds + fit.least_squares_seconds},
    });
    println!("{}", serde_json::to_string_pretty(&brief)?);
    Ok(())
}

fn run_one(a: &RunArgs) -> Result<()> {
    use ihmpc_paper::experiments::hopper_pipeline::{self as hp, SavedOffline};
    use ihmpc_paper::experiments::hopper_trials::{self, Controller, Criterion, Offline};
    use rayon::prelude::*;
    let starts = read_starts(&a.init)?;
    let where_ = |line: usize| {
        if starts.many {
            format!("{} line {line}", a.init.display())
        } else {
            a.init.display().to_string()
        }
    };
    let gait_config = gait_config(&a.task)?;
    let steps = hopper_trials::run_steps("--seconds", a.seconds, gait_config.hopper.time_step)?;
    check_horizon(a.horizon)?;
    check_gif_stride(a.gif_stride)?;
    let mut plant_config = match &a.plant_config {
        Some(p) => HopperConfig::from_file(p).context("--plant-config")?,
        None => HopperConfig::default(),
    };
    if let Some(t) = a.task.torque_limit {
        plant_config.torque_limit = t;
    }
    let plant = Hopper::new(plant_config).context("--plant-config")?;
    if (plant.time_step() - gait_config.hopper.time_step).abs() > 1e-15 {
        bail!(
            "--plant-config: time_step {} differs from the planner's {}",
            plant.time_step(),
            gait_config.hopper.time_step
        );
    }
    for (line, x) in &starts.states {
        plant.check_state(x, "state").with_context(|| where_(*line))?;
    }
    let saved = match &a.offline {
        None => None,
        Some(p) => {
            let s = SavedOffline::load(p).context("--offline")?;
            s.check_made_for(&gait_config).with_context(|| {
                format!(
                    "--offline {}: made for other settings than this run's (give `hopper offline` the same --target-speed, --gait-speed and --torque-limit)",
                    p.display()
                )
            })?;
            Some(s)
        }
    };
    let controller = match a.controller {
        ControllerArg::Ihmpc => Controller::Ihmpc,
        ControllerArg::Mpc => Controller::Mpc,
    };
    let settings = json!({
        "init": a.init.display().to_string(),
        "starts": starts.states.len(),
        "offline": a.offline.as_ref().map(|p| p.display().to_string()),
        "controller": controller,
        "horizon": a.horizon,
        "seconds": a.seconds,
        "restart_every_step": !a.no_restarts,
        "figures": !a.no_figures,
        "gif_stride": a.gif_stride,
        "gait": gait_config,
        "plant": plant.config(),
    });
    let run = super::new_run().with_settings(&settings)?;
    let dir = ihmpc::io::RunDir::begin(&a.out, &run, &RUN_OUTPUTS).context("--out")?;
    let (gait, fit) = match saved {
        Some(s) => s.into_stages().context("--offline")?,
        None => hp::offline(&gait_config).context("offline stages failed")?,
    };
    let off = Offline {
        gait: &gait,
        value: &fit.value,
        restart_every_step: !a.no_restarts,
    };
    let criterion = Criterion::for_gait(&gait);
    // One start: its run into `folder`, and its report.
    let one = |x: &Vector<NX>, folder: &Path| -> Result<serde_json::Value> {
        let (r, outcome) = off.trial(&plant, controller, a.horizon, x, steps, &[], &criterion)?;
        let traj =
            Trajectory::new(plant.time_step(), &r.states, Some(&r.controls)).with_config(plant.config());
        ihmpc::io::write_json(&folder.join("trajectory.json"), &traj)?;
        if !a.no_figures {
            ihmpc_paper::plot::hopper::draw_trajectory(
                &plant,
                &r.states,
                plant.time_step(),
                folder,
                8,
                a.gif_stride,
            )?;
        }
        Ok(json!({
            "success": outcome.success,
            "mean_speed": outcome.mean_speed,
            "outcome": outcome,
            "criterion": criterion,
            "controller": controller,
            "horizon": a.horizon,
            "restart_every_step": !a.no_restarts,
            "torque_limit": plant.config().torque_limit,
            "target_speed": gait.cost.target_speed,
            "gait_speed": gait_config.gait_speed,
            "speed_calibrated": gait.speed_calibrated,
            "seconds": a.seconds,
            "cycle_mean_speed": gait.summary.mean_speed,
        }))
    };
    let run_json = serde_json::to_value(&run)?;
    let printed = if starts.many {
        // Each start in its own folder, in parallel; the order and the bytes do not depend on
        // the number of threads.
        let reports = starts
            .states
            .par_iter()
            .enumerate()
            .map(|(k, (line, x))| {
                let folder = dir.path().join(format!("start-{k:05}"));
                let mut report = one(x, &folder).with_context(|| where_(*line))?;
                report["start"] = json!(k);
                report["line"] = json!(line);
                let mut file = report.clone();
                file["run"] = run_json.clone();
                ihmpc::io::write_json(&folder.join("outcome.json"), &file)?;
                Ok(report)
            })
            .collect::<Result<Vec<_>>>()?;
        let successes = reports.iter().filter(|r| r["success"] == true).count();
        let summary = json!({
            "run": run_json,
            "starts": reports.len(),
            "successes": successes,
            "success_rate": successes as f64 / reports.len() as f64,
            "outcomes": reports,
        });
        ihmpc::io::write_json(&dir.path().join("summary.json"), &summary)?;
        summary
    } else {
        let mut report = one(&starts.states[0].1, dir.path())?;
        report["run"] = run_json;
        ihmpc::io::write_json(&dir.path().join("outcome.json"), &report)?;
        report
    };
    dir.finish().context("--out")?;
    println!("{}", serde_json::to_string_pretty(&printed)?);
    Ok(())
}

fn live(a: &LiveArgs) -> Result<()> {
    use crate::live::hopper::{self as lh, HopperLive, LiveOptions};
    use std::sync::atomic::{AtomicBool, Ordering};
    check_horizon(a.horizon)?;
    let exit_after = match a.exit_after {
        None => None,
        Some(t) => Some(
            std::time::Duration::try_from_secs_f64(t)
                .ok()
                .filter(|d| !d.is_zero())
                .and_then(|d| Instant::now().checked_add(d).map(|_| d))
                .ok_or_else(|| anyhow!("--exit-after must be a positive number of seconds, got {t}"))?,
        ),
    };
    let plant_config = match &a.plant_config {
        Some(p) => Some(HopperConfig::from_file(p).context("--plant-config")?),
        None => None,
    };
    let listener = std::net::TcpListener::bind((a.host.as_str(), a.port))
        .with_context(|| format!("--host/--port: cannot listen on {}:{}", a.host, a.port))?;
    let mut gait_config = ihmpc_paper::experiments::hopper::GaitConfig::default();
    a.task.apply(&mut gait_config);
    eprintln!("optimising the limit cycle and fitting the value function ...");
    let (gait, fit) =
        ihmpc_paper::experiments::hopper_pipeline::offline(&gait_config).context("offline stages failed")?;
    let options = LiveOptions {
        horizon: a.horizon,
        restart_every_step: !a.no_restarts,
        seed: a.seed,
    };
    let mut session = HopperLive::new(gait, &fit, options)?;
    if let Some(cfg) = plant_config {
        session.set_plant(cfg).context("--plant-config")?;
    }
    if a.paused {
        session.set_clock(Some(true), None)?;
    }
    let addr = listener.local_addr().context("reading the listening address")?;
    println!("live view: http://{addr}/");
    std::io::stdout().flush()?;
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        if let Some(d) = exit_after {
            let stop = &stop;
            scope.spawn(move || {
                let end = Instant::now() + d;
                while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                stop.store(true, Ordering::Relaxed);
            });
        }
        lh::serve(&listener, session, true, Some(&a.host), &stop).context("serving the live view")
    })
}

fn check_gif_stride(stride: usize) -> Result<()> {
    if stride == 0 {
        bail!("--gif-stride must be at least 1");
    }
    Ok(())
}

fn check_horizon(h: usize) -> Result<()> {
    if h == 0 || h > ihmpc::ddp::MAX_HORIZON {
        bail!(
            "--horizon must be between 1 and {} steps, got {h}",
            ihmpc::ddp::MAX_HORIZON
        );
    }
    Ok(())
}
