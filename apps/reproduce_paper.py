#!/usr/bin/env python3
"""Run the paper's jumps on the whole-body robot and tabulate them.

    python apps/reproduce_paper.py --out DIR [--workers 2] [--no-paper-mode]

The cases (paper Sec. VI-C, Figs. jump14 and jumps): CoM apex 0.8 m at
1.5 m/s, 1.0 m at 0.5 m/s, 1.2 m at 1.0 m/s, 1.4 m from rest, and a landing on
a 5 deg upward slope (1.0 m at 0.5 m/s). Each runs with the default
configuration and, unless ``--no-paper-mode``, once more in the paper-literal
mode (``wslip_drake/configs/paper.yaml`` under ``--config`` and
``--config-text``), failures reported as they are.

Writes ``paper_jumps.md`` (the table), ``paper_jumps.json`` (the summaries)
and ``paper_jumps.png`` (CoM paths and apex errors).
"""

import json
import math
from concurrent.futures import ProcessPoolExecutor

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wslip_drake.cli import ArgumentParser, check_flag, prepare_out_dir, run_app  # noqa: E402
from wslip_drake.config import JumpConfig, load_app_config  # noqa: E402
from wslip_drake.config_loader import (  # noqa: E402
    add_config_arguments,
    describe_range,
    load_config,
)
from wslip_drake.configs import config_file  # noqa: E402
from wslip_drake.scenarios.paper_cases import (  # noqa: E402
    CASES,
    MODES,
    fmt,
    run_case,
    write_table,
)
from wslip_drake.sweep import WORKERS_RANGE
from wslip_drake.visualization import write_atomic  # noqa: E402


def plot(results, paths, path):
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, apex, _, _ in CASES:
        p = paths.get((name, "default"))
        if p is not None:
            line, = ax0.plot(p[0] - p[0, 0], p[1], label=name)
            ax0.axhline(apex, color=line.get_color(), lw=0.7, ls=":")
    ax0.set_xlabel("CoM travel [m]")
    ax0.set_ylabel("CoM height [m]")
    ax0.set_title("whole-body CoM paths (dotted: desired apex)")
    ax0.legend(fontsize=8)
    ax0.grid(alpha=0.3)
    x = np.arange(len(CASES))
    for k, mode in enumerate(MODES):
        label = f"{mode} configuration"
        errs = [100 * (results.get((n, mode), {}).get("achieved_com_apex_m", math.nan) - a)
                / a for n, a, _, _ in CASES]
        ax1.bar(x + (k - 0.5) * 0.38, errs, width=0.38, label=label)
    ax1.axhspan(-5, 5, color="0.9", zorder=0, label="±5 %")
    ax1.set_xticks(x, [n for n, *_ in CASES], rotation=20, fontsize=8)
    ax1.set_ylabel("apex error [%]")
    ax1.set_title("achieved vs desired CoM apex")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="output folder (default: a new runs/ folder)")
    parser.add_argument("--workers", type=int, default=2,
                        help=f"parallel jumps, in {describe_range(*WORKERS_RANGE)} (default 2)")
    parser.add_argument("--no-paper-mode", action="store_true",
                        help="skip the runs in the paper-literal mode")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    configs = {"default": load_app_config(JumpConfig, args)}
    if not args.no_paper_mode:
        configs["paper"] = load_config(JumpConfig, path=config_file("paper.yaml"),
                                       text=args.config_text,
                                       defaults=load_app_config(JumpConfig, args))
    workers = int(check_flag(args.workers, "--workers", *WORKERS_RANGE))
    out = prepare_out_dir(args.out, "paper")
    jobs = [(name, apex, speed, slope, mode, config)
            for mode, config in configs.items()
            for name, apex, speed, slope in CASES]
    results, paths = {}, {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for name, mode, summary, path in pool.map(run_case, jobs):
            results[(name, mode)] = summary
            paths[(name, mode)] = path
            tag = "" if mode == "default" else f" ({mode} mode)"
            print(f"{name}{tag}: apex {fmt(summary.get('achieved_com_apex_m', math.nan))} m, "
                  f"{'success' if summary.get('success') else 'failed'}", flush=True)
    table = write_table(results, out / "paper_jumps.md")
    plot(results, paths, out / "paper_jumps.png")
    write_atomic(out / "paper_jumps.json", json.dumps(
        {f"{n}{'' if m == 'default' else f' ({m} mode)'}": s for (n, m), s in results.items()},
        indent=2, default=float))
    print(table)
    return 0 if all(results.get((n, "default"), {}).get("success") for n, *_ in CASES) else 1


if __name__ == "__main__":
    run_app(main)
