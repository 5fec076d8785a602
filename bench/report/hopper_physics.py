#!/usr/bin/env python3
"""Write the measured tables of docs/physics.md from the commands' JSON.

    cargo run --release -- hopper --out out/hopper
    ./target/release/ihmpc bench hopper [--mujoco PYTHON] > out/bench_hopper.json
    python3 bench/report/hopper_physics.py out/hopper/summary.json out/bench_hopper.json

replaces the text between the `<!-- generated:hopper_physics -->` markers of docs/physics.md;
with `--check` it only says whether the file already holds what the JSON gives (exit 1 if not).
The published run's JSON is kept in docs/results/ (hopper-summary.json, bench-hopper.json),
which CI checks the docs against.
"""
import json
import sys
from pathlib import Path

BEGIN = "<!-- generated:hopper_physics begin -->"
END = "<!-- generated:hopper_physics end -->"
# MuJoCo 4.1.0 on this machine, the Table I hopper (issue figures; `ihmpc bench hopper
# --mujoco PYTHON` measures them again beside the step).
MUJOCO_TEN_2MS_STEP_US = 64.0
MUJOCO_TEN_2MS_JACOBIAN_US = 820.0


def pct(x):
    return f"{100 * x:.1f}%"


def table(summary, bench):
    s = summary
    phys = s["physics"]
    conv = s["convergence"]
    rec = s["recovery"]
    rows = []
    add = lambda q, goal, v: rows.append(f"| {q} | {goal} | {v} |")
    p, q = phys["plant"], phys["planner"]
    add("plant", "faithful", f"{p['integrator']}, {p['substeps']} substeps of {1e3 * p['substep_seconds']:.3g} ms, torque limit {p['torque_limit']} N m")
    add("planner's model", "either", f"{q['integrator']}, {q['substeps']} substeps of {1e3 * q['substep_seconds']:.3g} ms, torque limit {q['torque_limit']} N m")
    add("largest flight deviation from ballistic motion (`physics.max_ballistic_deviation`)", "< 1e-6 m/s per step",
        f"{phys['max_ballistic_deviation']:.2g} m/s")
    for name, e in sorted(phys["experiments"].items()):
        add(f"&nbsp;&nbsp;{name}: runs, flight steps, deviation", "", f"{e['runs']}, {e['flight_steps']}, {e['max_ballistic_deviation']:.2g} m/s")
    add("largest flight-step energy error (integrator, `max_flight_energy_error`)", "", f"{phys['max_flight_energy_error']:.3g} J")
    add("largest contact-step energy gain beyond the torques' work (`max_contact_energy_gain`)", "", f"{phys['max_contact_energy_gain']:.3g} J")
    c = s["cycle"]
    add("cycle mean speed", "0.9-1.1 m/s", f"{c['mean_speed']:.4f} m/s (target speed v* {c['target_speed']:.4f}, calibrated: {c['speed_calibrated']})")
    d = c["details"]
    add("cycle: contact / flight steps of 40, max torque", "", f"{d['contact_steps']} / {d['flight_steps']}, {d['max_torque']:.1f} N m")
    add("recovery", ">= 95% of >= 200", f"{rec['by_kind'] and sum(k['successes'] for k in rec['by_kind'].values())}/{rec['trials']} ({pct(rec['success_rate'])}); "
        + ", ".join(f"{k} {v['successes']}/{v['trials']}" for k, v in sorted(rec["by_kind"].items())))
    add("convergence: recovery with the plant's step halved", "within 5 points",
        f"{conv['recovery']['successes']}/{conv['recovery']['trials']} ({conv['substeps']} substeps; change {conv['recovery_change_points']:.1f} points)")
    add("convergence: steady speed with the plant's step halved", "within 2%",
        f"{conv['steady_mean_speed']:.4f} m/s ({100 * conv['steady_speed_relative_change']:+.2f}%)")
    add("pushes", "", f"{s['pushes']['successes']}/{s['pushes']['trials']}")
    pm = s["plain_mpc"]
    add("plain MPC (recovery starts; from the cycle)", "clearly worse",
        "; ".join(f"h {w['horizon']}: {w['recovery']['successes']}/{w['recovery']['trials']}, from cycle {'hops' if w['from_cycle']['success'] else 'falls'}" for w in pm["sweep"])
        + f" (IHMPC {pct(pm['ihmpc_success_rate'])})")
    ih = s["ihmpc"]
    add("MPC step median (`ihmpc.mpc_step_seconds_median`)", "<= 0.5 ms", f"{1e3 * ih['mpc_step_seconds_median']:.3f} ms (max {1e3 * ih['mpc_step_seconds_max']:.2f} ms), {ih['mean_iterations']:.2f} iterations per step")
    add("steady IHMPC from the cycle", "", f"{ih['mean_speed']:.4f} m/s, average cost {ih['average_cost']:.2f} (cycle {ih['cycle_average_cost']:.2f})")
    me = s["model_error"]
    add(f"model error: {me['top_length']} m top segment, run from the cycle", "", f"{'hops' if me['success'] else 'does not hop'} ({me['outcome']['reason']})")
    add(f"model error: {me['top_length']} m top segment, 30 starts", "", f"{me['recovery']['successes']}/{me['recovery']['trials']} ({me['recovery_strict']['successes']} at the cycle's speed)")
    for w in me.get("sweep", []):
        add(f"&nbsp;&nbsp;top segment {w['top_length']} m", "", f"{w['recovery']['successes']}/{w['recovery']['trials']} ({w['recovery_strict']['successes']} at the cycle's speed)")
    add("pipeline (`seconds.total`)", "< 3 min", f"{s['seconds']['total']:.1f} s (cycle {s['seconds']['cycle']:.1f} s, figures {s['seconds']['figures']:.1f} s)")
    if bench:
        st, jc = 1e6 * bench["step_seconds"], 1e6 * bench["jacobian_seconds"]
        mj = bench.get("mujoco")
        if mj:
            # Measured side by side (`--mujoco PYTHON`).
            ten = mj["ten_2ms_steps"]
            ms, mjac = 1e6 * ten["steps_seconds"], 1e6 * ten["jacobian_seconds"]
            where = f"MuJoCo {mj['mujoco_version']} measured in the same run"
        else:
            ms, mjac = MUJOCO_TEN_2MS_STEP_US, MUJOCO_TEN_2MS_JACOBIAN_US
            where = "MuJoCo 4.1.0 measured on this machine earlier"
        add("`ihmpc bench hopper`: one 20 ms plant step in contact", f"<= 0.5 x ten 2 ms MuJoCo steps ({ms:.1f} us, {where})",
            f"{st:.1f} us ({st / ms:.2f} x)")
        add("`ihmpc bench hopper`: its exact Jacobians", f"<= 0.25 x MuJoCo's, chained ({mjac:.0f} us)",
            f"{jc:.1f} us ({jc / mjac:.3f} x)")
        ly = bench.get("lying")
        if ly:
            add("&nbsp;&nbsp;lying on the ground (all six spheres in the solve): step, Jacobians", "", f"{1e6 * ly['step_seconds']:.1f} us, {1e6 * ly['jacobian_seconds']:.1f} us")
    head = "| quantity | goal | measured |\n|---|---|---|\n"
    return head + "\n".join(rows) + "\n"


def main():
    args = [a for a in sys.argv[1:] if a != "--check"]
    check = "--check" in sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    summary = json.loads(Path(args[0]).read_text())
    bench = json.loads(Path(args[1]).read_text()) if len(args) > 1 else None
    doc = Path(__file__).resolve().parents[2] / "docs" / "physics.md"
    text = doc.read_text()
    i, j = text.index(BEGIN) + len(BEGIN), text.index(END)
    new = text[:i] + "\n" + table(summary, bench) + text[j:]
    if check:
        if new != text:
            sys.exit("docs/physics.md differs from what the JSON gives; run without --check")
        return
    doc.write_text(new)


if __name__ == "__main__":
    main()
