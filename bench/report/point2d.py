#!/usr/bin/env python3
"""Write the measured tables of the 2D problem (docs/point2d.md, docs/benchmarks.md) from the
summary.json of `ihmpc point2d`.

    cargo run --release -- point2d --out out/point2d --horizons 2,12,20,40
    python3 bench/report/point2d.py out/point2d/summary.json

replaces the text between the `<!-- generated:point2d_* begin/end -->` markers of both files;
with `--check` it only says whether the files already hold what the JSON gives (exit 1 if
not). The published run's summary is kept in docs/results/point2d-summary.json, which CI
checks the docs against.
"""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def pct(x):
    s = f"{100 * x:.1f}"
    return ("100" if s == "100.0" else s) + "%"


def quantities(s):
    m, c = s["mdp"], s["cycle"]
    p = s["problem"]
    spacing = (p["x_max"][0] - p["x_min"][0]) / (m["grid_nodes"][0] - 1)
    lo, hi = m["cycle_radius_range"]
    rows = [
        "| quantity | value |",
        "|---|---|",
        f"| MDP average cost per step `mdp.average_cost` | {m['average_cost']:.5e} ({m['average_cost_per_time']:.5f} per unit time) |",
        f"| MDP cycle period `mdp.cycle_period_steps` (`mdp.cycle_period`) | {m['cycle_period_steps']} ({m['cycle_period']:.2f}) |",
        f"| MDP cycle radius range | {lo:.3f} to {hi:.3f} |",
        f"| MDP cycle's own average cost on the continuous dynamics | {m['cycle_average_cost']:.4e} per step |",
        f"| optimised {c['period_steps']}-step cycle, average cost `cycle.average_cost` | {c['average_cost']:.5e} per step ({c['average_cost_per_time']:.5f} per unit time) |",
        f"| `cycle.max_dynamics_residual` | {c['max_dynamics_residual']:.2g} |",
        f"| `cycle.distance_to_mdp_cycle` (mean / max) | {c['distance_to_mdp_cycle']:.4f} / {c['distance_to_mdp_cycle_max']:.4f} "
        f"({c['distance_to_mdp_cycle'] / spacing:.2f} / {c['distance_to_mdp_cycle_max'] / spacing:.2f} of the grid spacing {spacing:.4f}) |",
    ]
    return "\n".join(rows)


def policies(s):
    keys = ["linear_feedback"] + sorted(
        (k for k in s["policy_agreement"] if k.startswith("ihmpc_h")), key=lambda k: int(k[len("ihmpc_h"):])
    )
    return keys


def name(k, terminal=None):
    if k == "linear_feedback":
        return "linear feedback"
    label = {"far_field": "far field", "paper": "paper's models"}.get(terminal)
    return f"IHMPC h = {k[len('ihmpc_h'):]}" + (f", {label}" if label else "")


def agreement(s):
    keys = policies(s)
    bands = s["policy_agreement_by_distance"][keys[0]]
    total = sum(b["states"] for b in bands)

    def band(b):
        if b["to"] is None:
            return f">= {b['from']:g} ({b['states']})"
        if b["from"] == 0:
            return f"distance < {b['to']:g} ({b['states']})"
        return f"{b['from']:g}-{b['to']:g} ({b['states']})"

    rows = [
        "| policy | all " + f"{total:,}" + " | " + " | ".join(band(b) for b in bands) + " |",
        "|---|---|" + "---|" * len(bands),
    ]
    terminal = s.get("terminal", "paper")
    paper = s.get("policy_agreement_paper_terminal", {})
    paper_bands = s.get("policy_agreement_by_distance_paper_terminal", {})
    for k in keys:
        cells = [pct(s["policy_agreement"][k])] + [pct(b["agreement"]) for b in s["policy_agreement_by_distance"][k]]
        rows.append(f"| {name(k, terminal if k != 'linear_feedback' else None)} | " + " | ".join(cells) + " |")
        if k in paper:
            cells = [pct(paper[k])] + [pct(b["agreement"]) for b in paper_bands[k]]
            rows.append(f"| {name(k, 'paper')} | " + " | ".join(cells) + " |")
    h12 = s["policy_agreement"].get("ihmpc_h12")
    if h12 is not None:
        def verdict(aim):
            return "reached" if h12 >= aim else "**not reached**"
        with_what = "with the default terminal cost (the far field)" if terminal == "far_field" else "with the paper's models"
        rows += ["", f"At horizon 12 {with_what}: {pct(h12)} (`policy_agreement.ihmpc_h12`); the aim of 95% "
                 f"is {verdict(0.95)}, the goal of 98% {verdict(0.98)}."]
        if "ihmpc_h12" in paper:
            rows[-1] += f" With the paper's quadratic models alone: {pct(paper['ihmpc_h12'])} (`policy_agreement_paper_terminal.ihmpc_h12`)."
    return "\n".join(rows)


def benchmarks(s):
    keys = policies(s)
    a = s["policy_agreement"]
    rows = [
        "| `ihmpc point2d` (published run, docs/results/point2d-summary.json) | value |",
        "|---|---|",
        "| agreement with the MDP policy (within 5% of the control range) | "
        + ", ".join(f"{name(k, s.get('terminal') if k != 'linear_feedback' else None)} {pct(a[k])}" for k in keys)
        + "".join(
            f", {name(k, 'paper')} {pct(v)}"
            for k, v in sorted(s.get("policy_agreement_paper_terminal", {}).items(), key=lambda kv: int(kv[0][len("ihmpc_h"):]))
        )
        + " |",
        f"| optimised cycle: average cost per step, max dynamics residual | {s['cycle']['average_cost']:.5e}, {s['cycle']['max_dynamics_residual']:.2g} |",
        f"| seconds: MDP solve, limit cycle, value fit (with the far field's), policy maps | {s['seconds']['mdp_solve']:.2f}, {s['seconds']['cycle']:.4f}, {s['seconds']['value']:.2f}, {s['seconds']['policies']:.1f} |",
    ]
    return "\n".join(rows)


def replace(text, tag, body):
    begin, end = f"<!-- generated:{tag} begin -->", f"<!-- generated:{tag} end -->"
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        sys.exit(f"the markers of {tag} are missing")
    return text[: i + len(begin)] + "\n" + body + "\n" + text[j:]


def main():
    args = [a for a in sys.argv[1:] if a != "--check"]
    check = "--check" in sys.argv[1:]
    if len(args) != 1:
        sys.exit(__doc__)
    s = json.loads(Path(args[0]).read_text())
    targets = {
        ROOT / "docs/point2d.md": [("point2d_quantities", quantities(s)), ("point2d_agreement", agreement(s))],
        ROOT / "docs/benchmarks.md": [("point2d_benchmarks", benchmarks(s))],
    }
    stale = []
    for path, blocks in targets.items():
        old = path.read_text()
        new = old
        for tag, body in blocks:
            new = replace(new, tag, body)
        if new != old:
            stale.append(path)
            if not check:
                path.write_text(new)
    if check and stale:
        sys.exit(", ".join(str(p.relative_to(ROOT)) for p in stale) + " differ from what the JSON gives; run without --check")


if __name__ == "__main__":
    main()
