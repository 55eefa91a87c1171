"""The paper's disparity and depth metrics: one implementation for the CLI, training validation and datasets.

Definitions follow MODE's evaluation, which the paper reuses (``shared/spec/datasets.md``):

- disparity, on ``0 < gt <= max_disparity`` and finite: MAE, RMSE (pixels), ``px1/px3/px5`` = % of pixels
  with ``|e| >= 1/3/5``, ``d1`` = % with ``|e| >= 3`` and ``|e| >= 0.05 gt``;
- depth (range, meters), on ``0 < gt <= max_depth`` and finite: MAE, RMSE, AbsRel = mean(|p-t|/t),
  ``sqrel`` = mean((p-t)²/t) (the usual SqRel), ``sqrel_paper`` = mean((p-t)²/t²) (what MODE's code and so the
  paper's tables compute), SILog = sqrt(mean(g²) - mean(g)²) with g = log p - log t, and
  ``delta1/2/3`` = % with max(p/t, t/p) < 1.25^k.

Depth metrics are computed on the evaluated pixels the prediction covers (``p > 0`` and finite);
``coverage`` is that fraction of the evaluated pixels, so a method cannot improve its errors by leaving
hard pixels empty without it showing. Inputs are numpy arrays or torch tensors of any matching shape
(all pixels are pooled); the arithmetic is float64 on the input's device. Values are Python floats;
a metric over zero pixels is NaN.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np
import torch

Array = Any  # np.ndarray | torch.Tensor

DISPARITY_KEYS = ("mae", "rmse", "px1", "px3", "px5", "d1")
DEPTH_KEYS = ("mae", "rmse", "absrel", "sqrel", "sqrel_paper", "silog", "delta1", "delta2", "delta3")

#: column headers of the metric table, in the paper's order
LABELS = {"mae": "MAE", "rmse": "RMSE", "px1": ">1px%", "px3": ">3px%", "px5": ">5px%", "d1": "D1%",
          "absrel": "AbsRel", "sqrel": "SqRel", "sqrel_paper": "SqRel(paper)", "silog": "SILog",
          "delta1": "d1%", "delta2": "d2%", "delta3": "d3%", "coverage": "cover%"}


def _as_tensor(x: Array, device=None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(device=device if device is not None else x.device, dtype=torch.float64)
    return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device)


def _evaluated(pred: Array, gt: Array, limit: float | None, mask: Array | None):
    """float64 tensors (pred, gt) and the evaluated mask ``0 < gt <= limit``, finite, ``& mask``."""
    device = pred.device if isinstance(pred, torch.Tensor) else (gt.device if isinstance(gt, torch.Tensor) else None)
    p, t = _as_tensor(pred, device), _as_tensor(gt, device)
    if p.shape != t.shape:
        raise ValueError(f"prediction {tuple(p.shape)} and ground truth {tuple(t.shape)} differ in shape")
    ok = torch.isfinite(t) & (t > 0)
    if limit is not None:
        ok &= t <= limit
    if mask is not None:
        m = mask.to(device=t.device) if isinstance(mask, torch.Tensor) else torch.as_tensor(np.asarray(mask), device=t.device)
        if m.shape != t.shape:
            raise ValueError(f"mask {tuple(m.shape)} and ground truth {tuple(t.shape)} differ in shape")
        ok &= m.bool()
    return p, t, ok


def _mean(x: torch.Tensor) -> float:
    return float(x.mean()) if x.numel() else math.nan


def disparity_metrics(pred: Array, gt: Array, max_disparity: float | None = None, mask: Array | None = None) -> dict:
    """Disparity errors (pixels; px*/d1 in %) on finite ``0 < gt <= max_disparity`` (``& mask``).

    Pixels whose prediction is not finite are left out; ``coverage`` is the fraction kept, ``n`` their count.
    """
    p, t, ok = _evaluated(pred, gt, max_disparity, mask)
    n_eval = int(ok.sum())
    ok &= torch.isfinite(p)
    e = (p[ok] - t[ok]).abs()
    tk = t[ok]
    out = {"mae": _mean(e), "rmse": math.sqrt(_mean(e * e)) if e.numel() else math.nan,
           "px1": 100 * _mean((e >= 1).double()), "px3": 100 * _mean((e >= 3).double()),
           "px5": 100 * _mean((e >= 5).double()), "d1": 100 * _mean(((e >= 3) & (e >= 0.05 * tk)).double())}
    out["coverage"] = int(ok.sum()) / n_eval if n_eval else math.nan
    out["n"] = int(ok.sum())
    return out


def depth_metrics(pred: Array, gt: Array, max_depth: float | None = None, mask: Array | None = None) -> dict:
    """Depth (range) errors in meters (delta* and nothing else in %) on finite ``0 < gt <= max_depth``.

    Errors are over the evaluated pixels with a prediction (``pred > 0``, finite); ``coverage`` in [0, 1]
    is their fraction of the evaluated pixels and ``n`` their count.
    """
    p, t, ok = _evaluated(pred, gt, max_depth, mask)
    n_eval = int(ok.sum())
    ok &= torch.isfinite(p) & (p > 0)
    p, t = p[ok], t[ok]
    d = p - t
    g = torch.log(p) - torch.log(t)
    ratio = torch.maximum(p / t, t / p)
    var = _mean(g * g) - _mean(g) ** 2
    out = {"mae": _mean(d.abs()), "rmse": math.sqrt(_mean(d * d)) if d.numel() else math.nan,
           "absrel": _mean(d.abs() / t), "sqrel": _mean(d * d / t), "sqrel_paper": _mean(d * d / (t * t)),
           "silog": math.sqrt(max(var, 0.0)) if g.numel() else math.nan}
    for k in (1, 2, 3):
        out[f"delta{k}"] = 100 * _mean((ratio < 1.25 ** k).double())
    out["coverage"] = int(ok.sum()) / n_eval if n_eval else math.nan
    out["n"] = int(ok.sum())
    return out


def mean_metrics(rows: Iterable[Mapping[str, float]]) -> dict:
    """Average per-image metric dicts key by key (as MODE averages over the test frames); ``n`` is summed.

    NaN entries (images with nothing to evaluate) are skipped.
    """
    rows = list(rows)
    keys = [k for k in (rows[0] if rows else {})]
    out = {}
    for k in keys:
        vals = [float(r[k]) for r in rows if k in r and not math.isnan(float(r[k]))]
        if k == "n":
            out[k] = int(sum(vals))
        else:
            out[k] = sum(vals) / len(vals) if vals else math.nan
    return out


def format_metrics_table(rows: Mapping[str, Mapping[str, float]], digits: int = 4) -> str:
    """A fixed-width text table, one line per row name, columns in the paper's order.

    Disparity tables show MAE RMSE >1px% >3px% >5px% D1%, depth tables MAE RMSE AbsRel SqRel SqRel(paper)
    SILog d1% d2% d3%; coverage (as %) is appended when present. Columns are the known keys found in any row.
    """
    present = set().union(*(r.keys() for r in rows.values())) if rows else set()
    order = [k for k in dict.fromkeys(DISPARITY_KEYS + DEPTH_KEYS + ("coverage",)) if k in present]
    if {"absrel", "delta1"} & present:  # a depth table: disparity-only columns would be empty
        order = [k for k in order if k not in ("px1", "px3", "px5", "d1")]
    name_w = max([len("method")] + [len(str(n)) for n in rows])

    def cell(row, k):
        v = row.get(k)
        if v is None:
            return "-"
        v = 100 * float(v) if k == "coverage" else float(v)
        return "nan" if math.isnan(v) else f"{v:.{digits}f}"

    cells = {n: [cell(r, k) for k in order] for n, r in rows.items()}
    widths = [max([len(LABELS[k])] + [len(c[i]) for c in cells.values()]) for i, k in enumerate(order)]
    lines = ["  ".join([f"{'method':<{name_w}}"] + [f"{LABELS[k]:>{w}}" for k, w in zip(order, widths)])]
    lines.append("-" * len(lines[0]))
    for n, c in cells.items():
        lines.append("  ".join([f"{str(n):<{name_w}}"] + [f"{x:>{w}}" for x, w in zip(c, widths)]))
    return "\n".join(lines)
