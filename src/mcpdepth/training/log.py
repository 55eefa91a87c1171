"""Training feedback: a CSV log (appended across resumes), TensorBoard when installed, a PNG of the curves.

Rows are ``(kind, epoch, step, name, value)`` with kind ``train`` (per logged step) or ``val`` (per
epoch). Only the main process writes. On resume, rows past the checkpoint's step are dropped first,
so the log of a resumed run reads as the log of an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from pathlib import Path

from ..io.atomic import write_bytes_atomic, write_text_atomic

FIELDS = ["kind", "epoch", "step", "name", "value"]
CSV_NAME = "log.csv"
PLOT_NAME = "curves.png"


class RunLog:
    """CSV (+ optional TensorBoard) log in ``out``; ``enabled=False`` (non-main ranks) makes every call a no-op."""

    def __init__(self, out: str | Path, enabled: bool = True, tensorboard: bool = True, resume_step: int | None = None):
        self.out = Path(out)
        self.enabled = enabled
        self.path = self.out / CSV_NAME
        self._writer = None
        if not enabled:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        self._truncate(resume_step)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(str(self.out / "tensorboard"))
            except ImportError:  # tensorboard is optional
                self._writer = None

    def _truncate(self, resume_step: int | None) -> None:
        """Keep the rows a resumed run would have written itself (``step <= resume_step``); fresh runs start empty."""
        rows = read_log(self.path) if (resume_step is not None and self.path.is_file()) else []
        rows = [r for r in rows if int(r["step"]) <= (resume_step or 0)]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
        write_text_atomic(self.path, buf.getvalue())

    def log(self, kind: str, epoch: int, step: int, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FIELDS)
            for name, value in values.items():
                w.writerow({"kind": kind, "epoch": epoch, "step": step, "name": name, "value": f"{float(value):.8g}"})
        if self._writer is not None:
            for name, value in values.items():
                self._writer.add_scalar(f"{kind}/{name}", float(value), step)

    def plot(self) -> Path | None:
        """Write ``curves.png``: training loss over steps and every validation metric over epochs."""
        if not self.enabled:
            return None
        return plot_curves(read_log(self.path), self.out / PLOT_NAME)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def read_log(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def plot_curves(rows: list[dict[str, str]], path: str | Path) -> Path:
    """One panel for the training loss, one per validation metric (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in rows:
        x = float(r["step"]) if r["kind"] == "train" else float(r["epoch"])
        series[(r["kind"], r["name"])].append((x, float(r["value"])))
    keys = sorted(series, key=lambda k: (k[0] != "train", k[1]))
    n = max(len(keys), 1)
    cols = min(n, 3)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.5 * cols, 3.2 * nrows), squeeze=False)
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    for ax, key in zip(axes.ravel(), keys):
        xs, ys = zip(*series[key])
        ax.plot(xs, ys, marker="o" if key[0] == "val" else None, markersize=3)
        ax.set_title(f"{key[0]} {key[1]}", fontsize=9)
        ax.set_xlabel("step" if key[0] == "train" else "epoch", fontsize=8)
        ax.grid(alpha=0.3)
        if key[1] == "loss" and min(ys) > 0:
            ax.set_yscale("log")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())
