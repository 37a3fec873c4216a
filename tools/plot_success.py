"""Success against box height with the Wilson 95 % bands, from ``parkour eval`` sweep files.

    python tools/plot_success.py OUT.png LABEL=POLICY/eval/NAME [LABEL=DIR ...]

Each DIR holds a ``height_sweep.csv`` (``parkour eval --out DIR``); the rows of orientation
``all`` are drawn: the success rate per height and its Wilson interval (the file's ``ci_low`` /
``ci_high``) as a band.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_all(folder: Path) -> list[tuple[float, float, float, float]]:
    """(height, success, ci_low, ci_high) of the ``all`` rows, by height."""
    with open(folder / "height_sweep.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["orientation"] == "all"]
    return sorted((float(r["height_m"]), float(r["success_rate"]), float(r["ci_low"]),
                   float(r["ci_high"])) for r in rows)


def main(argv: list[str]) -> int:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    fig, ax = plt.subplots(figsize=(7, 4))
    for spec in argv[1:]:
        label, folder = spec.split("=", 1)
        if not (Path(folder) / "height_sweep.csv").is_file():
            print(f"error: {folder}/height_sweep.csv not found", file=sys.stderr)
            return 2
        h, s, lo, hi = zip(*read_all(Path(folder)), strict=True)
        line, = ax.plot(h, s, marker="o", ms=3, label=label)
        ax.fill_between(h, lo, hi, color=line.get_color(), alpha=0.2)
    ax.axvline(0.275, color="grey", ls=":", lw=1)
    ax.set(xlabel="box height (m)", ylabel="success rate (Wilson 95 %)", ylim=(0, 1.02),
           title="the paper's protocol: success against box height")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(argv[0], dpi=110)
    print(argv[0])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
