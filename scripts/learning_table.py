#!/usr/bin/env python3
"""Build the README's learning table from pipeline ``summary.json`` files.

    python scripts/learning_table.py RUNS_DIR [RUNS_DIR ...] [--out table.md]

Every ``summary.json`` under the given directories (``trackleg pipeline ENV_ID
--seed S --out DIR``) is one training run. Runs of the same env are one row:
the learned policy's held-out success as mean and worst over the training
seeds (and the spread, worst to best), the baselines evaluated on the same
held-out plans (open loop, TVLQR, the expert where present), the final error,
the training wall time, the date and the command of each run. Nothing in the
table is typed by hand.

An RL-baseline summary (``"kind": "rl"`` with ``algo``, ``env_id``,
``timesteps``, ``success_rate``) is listed in a second table.

    python scripts/learning_table.py RUNS_DIR ... --reports EVAL.json ...

adds a third table from evaluation reports (``trackleg evaluate ENV_ID
CONTROLLER --json EVAL.json``, e.g. the expert on the pipelines' held-out
seeds): controller, success, arrived, episodes and seeds, re-plan time, and
the command that reproduces the report.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

from trackleg_gym.envs import ENV_IDS


def _short(env_id: str) -> str:
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def _rank(env_id: str) -> tuple[int, str]:
    """Sort key of a row: the registry's order of the envs (the catalog's
    records), then envs it does not know by id."""
    order = [_short(e) for e in ENV_IDS]
    return (order.index(_short(env_id)) if _short(env_id) in order else len(order), env_id)


def load(paths) -> list[dict]:
    """The summaries under ``paths`` (files or directories, searched recursively).

    Raises:
        ValueError: a file that is not a summary (names the file).
    """
    runs = []
    for p in paths:
        p = Path(p)
        files = [p] if p.is_file() else sorted(p.rglob("summary.json"))
        if not p.exists():
            raise ValueError(f"{p}: no such file or directory")
        for f in files:
            try:
                d = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise ValueError(f"{f}: not a readable JSON summary ({e})") from None
            if not isinstance(d, dict) or "env_id" not in d:
                raise ValueError(f"{f}: not a pipeline or RL summary (no env_id)")
            d["_path"] = str(f)
            runs.append(d)
    return runs


def load_reports(paths) -> list[dict]:
    """Evaluation reports (``trackleg evaluate ... --json``).

    Raises:
        ValueError: a file that is not an evaluation report (names the file).
    """
    out = []
    for p in paths:
        p = Path(p)
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{p}: not a readable JSON evaluation report ({e})") from None
        need = ("env_id", "controller", "episodes", "seed", "success_rate", "plan_failures")
        if not isinstance(d, dict) or any(k not in d for k in need):
            raise ValueError(f"{p}: not an evaluation report (needs {', '.join(need)})")
        out.append(d)
    return out


def reports_table(reports: list[dict]) -> str:
    """Markdown rows of evaluation reports, with the command of each."""
    lines = ["| env | controller | held-out success | arrived | episodes (seeds) | re-plan ms median / p95 "
             "| command |", "|---|---|---|---|---|---|---|"]
    for r in sorted(reports, key=lambda r: (_rank(r["env_id"]), r["controller"], r.get("noise", 0.0),
                                            r.get("noise_during", "episode"))):
        n, s0 = int(r["episodes"]), int(r["seed"])
        noise = float(r.get("noise", 0.0) or 0.0)
        motion = noise and r.get("noise_during", "episode") == "motion"
        ctrl = r["controller"] + (f", noise {noise:g}" if noise else "") + (" during the motion" if motion else "")
        e = r.get("expert") or {}
        ms = f"{e['ms_median']:.0f} / {e['ms_p95']:.0f}" if e.get("ms_median") is not None else "—"
        cmd = (f"trackleg evaluate {r['env_id']} {r['controller']} --episodes {n} --seed {s0}"
               + (f" --noise {noise:g}" if noise else "") + (" --noise-during motion" if motion else ""))
        planned = n - int(r["plan_failures"])
        lines.append(f"| {_short(r['env_id'])} | {ctrl} | {_pct(r['success_rate'])} "
                     f"| {_pct(r.get('arrived_rate'))} | {planned} ({s0}-{s0 + n - 1}) | {ms} | `{cmd}` |")
    return "\n".join(lines) + "\n"


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.0f} %"


def _expert_cell(env: str, rs: list[dict], reports) -> str | None:
    """The expert column from a noise-free expert report on the runs' own
    held-out seeds (the report's first seed is theirs), with its episode
    count where it covers fewer episodes than the runs; None if there is none."""
    seeds = {r["evaluation"]["policy"].get("seed") for r in rs}
    eps = max(int(r["evaluation"]["policy"]["episodes"]) for r in rs)
    for rep in reports:
        if (rep["env_id"] == env and rep["controller"] == "expert" and not rep.get("noise")
                and int(rep["seed"]) in seeds):
            n = int(rep["episodes"])
            return _pct(rep["success_rate"]) + (f" ({n} of {eps})" if n < eps else "")
    return None


def table(runs: list[dict], reports=()) -> str:
    """The markdown tables (learned policies, then RL baselines). ``reports``:
    evaluation reports; a noise-free expert report on a row's held-out seeds
    fills that row's expert column where its runs did not evaluate the expert."""
    by_env: dict[str, list[dict]] = defaultdict(list)
    rl: list[dict] = []
    for r in runs:
        (rl if r.get("kind") == "rl" else by_env[r["env_id"]]).append(r)
    lines = ["| env | learned policy: mean (worst) | spread | runs x held-out episodes | open loop | TVLQR "
             "| expert | policy final error (m) | training time / run | date | command |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    envs = sorted(by_env, key=_rank)
    for env in envs:
        rs = sorted(by_env[env], key=lambda r: r.get("seed", 0))
        succ = [r["evaluation"]["policy"]["success_rate"] for r in rs]
        eps = {r["evaluation"]["policy"]["episodes"] for r in rs}

        def base(name, rs=rs):
            vals = [r["evaluation"][name]["success_rate"] for r in rs if name in r.get("evaluation", {})]
            return sum(vals) / len(vals) if vals else None

        fe = sum(r["evaluation"]["policy"]["final_error_mean"] for r in rs) / len(rs)
        ts = [r.get("train_seconds", r.get("total_seconds", 0.0)) for r in rs]
        dates = sorted({r.get("date", "?")[:10] for r in rs})
        cmds = sorted({r.get("command", "?") for r in rs})
        cmd = cmds[0] if len(cmds) == 1 else f"{cmds[0]} (+{len(cmds) - 1} more)"
        lines.append(
            f"| {_short(env)} | {_pct(sum(succ) / len(succ))} ({_pct(min(succ))}) "
            f"| {100 * (max(succ) - min(succ)):.0f} pts | {len(rs)} x {'/'.join(map(str, sorted(eps)))} "
            f"| {_pct(base('open-loop'))} | {_pct(base('tvlqr'))} "
            f"| {_pct(base('expert')) if base('expert') is not None else (_expert_cell(env, rs, reports) or '—')} "
            f"| {fe:.3f} "
            f"| {sum(ts) / len(ts) / 60:.1f} min | {', '.join(dates)} | `{cmd}` |")
    if rl:
        lines += ["", "| env | RL baseline | env steps | held-out success | training time | date | command |",
                  "|---|---|---|---|---|---|---|"]
        for r in sorted(rl, key=lambda r: (_rank(r["env_id"])[0], r.get("algo", ""))):
            lines.append(f"| {_short(r['env_id'])} | {r.get('algo', '?')} | {r.get('timesteps', '?')} "
                         f"| {_pct(r.get('success_rate'))} | {r.get('train_seconds', 0) / 60:.1f} min "
                         f"| {r.get('date', '?')[:10]} | `{r.get('command', '?')}` |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("paths", nargs="+", help="summary.json files or directories holding them")
    ap.add_argument("--reports", nargs="+", default=(), metavar="EVAL_JSON",
                    help="evaluation reports (trackleg evaluate --json) for a third table")
    ap.add_argument("--out", default=None, help="write the table here (default: print it)")
    args = ap.parse_args(argv)
    try:
        runs = load(args.paths)
        reports = load_reports(args.reports)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not runs:
        print(f"error: no summary.json under {', '.join(args.paths)}", file=sys.stderr)
        return 2
    text = table(runs, reports)
    if reports:
        text += "\n" + reports_table(reports)
    if args.out:
        tmp = Path(args.out).with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(args.out)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
