"""Decoders fitted on the train split, regularised on val, scored on test.

- **linear** (the primary decoder, as Alain & Bengio's linear probes and EmbCLIP's): ridge
  regression for regression targets, L2-regularised logistic regression for classes and map cells.
  Ridge is solved in closed form for the whole grid of penalties from one eigendecomposition of
  the train Gram matrix (exact, and far cheaper than a fit per penalty); the penalty with the best
  val R² wins. Logistic regression is full-batch L-BFGS in torch (convex, so it reaches the same
  optimum as scikit-learn's ``lbfgs`` solver), fitted from the strongest penalty to the weakest with
  warm starts; the penalty with the best val balanced accuracy (IoU for maps) wins. Classes are
  weighted inversely to their train frequency, so the decoder aims at balanced accuracy.
- **mlp** (secondary): one small network per representation and task, a shared hidden layer and a
  head per target, trained with Adam on the sum of the targets' losses; its weight decay and its
  epoch (early stopping) are chosen on the val loss. More expressive than a linear read-out, so
  it needs the shuffled control task to mean anything (Hewitt & Liang 2019).
- **constant**: the train mean (regression), majority class, majority per map cell: the floor.

Inputs are standardised with the train split's mean and standard deviation; a representation wider
than the belief (the memoryless control's 1568 numbers) is read through its top principal
components on the train split, as many as the belief has units (`Projection`).

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> x = rng.standard_normal((200, 5)); y = x @ np.arange(5.0)[:, None]
>>> fit = RidgeSolver(x).fit(y, np.ones(200, bool), x, y, np.ones(200, bool))
>>> bool(np.allclose(fit.predict(x), y, atol=1e-2)), fit.penalty > 0
(True, True)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from embodied_aux.decode.targets import Target

__all__ = ["LOGISTIC_PENALTIES", "MLP_HIDDEN", "MLP_WEIGHT_DECAYS", "RIDGE_PENALTIES", "LinearFit", "Projection", "RidgeSolver", "Standardizer",
           "constant_predictions", "fit_logistic", "fit_mlp"]

#: ridge penalties, times the number of train steps (inputs standardised: the Gram's diagonal is ~ steps)
RIDGE_PENALTIES: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: logistic L2 penalties on the mean loss, strongest first (warm starts run down the path)
LOGISTIC_PENALTIES: tuple[float, ...] = (1e-1, 1e-2, 1e-3, 1e-4)
MLP_HIDDEN = 128
MLP_WEIGHT_DECAYS: tuple[float, ...] = (1e-4, 1e-2)
MLP_EPOCHS = 30
MLP_PATIENCE = 4


class Standardizer:
    """z-scores with the train rows' mean and standard deviation (constant columns: divided by 1)."""

    def __init__(self, x: np.ndarray) -> None:
        self.mean = x.mean(axis=0)
        sd = x.std(axis=0)
        self.scale = np.where(sd > 1e-8, sd, 1.0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.scale


class Projection:
    """Standardise, then keep the top ``width`` principal components of the train rows (all of them
    when there are no more columns): a wider representation is read through as many inputs as the
    belief has (the memoryless control's 1568 numbers through the belief's 512)."""

    def __init__(self, x: np.ndarray, width: int | None = None) -> None:
        self.scale = Standardizer(x)
        self.basis: np.ndarray | None = None
        if width is not None and x.shape[1] > width:
            z = self.scale(x)
            if len(z) < z.shape[1]:  # fewer rows than columns: the components from the rows' Gram matrix
                vals, u = np.linalg.eigh(z @ z.T)
                keep = np.argsort(vals)[::-1][:width]
                keep = keep[vals[keep] > 1e-9 * max(vals.max(), 1e-30)]
                self.basis = (z.T @ u[:, keep]) / np.sqrt(vals[keep])[None, :]
            else:
                _, vecs = np.linalg.eigh(z.T @ z)
                self.basis = vecs[:, ::-1][:, :width].copy()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        z = self.scale(x)
        return z if self.basis is None else z @ self.basis


@dataclass
class LinearFit:
    """A fitted linear decoder: ``x @ weight + bias`` (logistic: scores are probabilities)."""

    weight: np.ndarray
    bias: np.ndarray
    penalty: float
    kind: str = "ridge"

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = x @ self.weight + self.bias
        if self.kind == "softmax":
            z = z - z.max(axis=1, keepdims=True)
            e = np.exp(z)
            return e / e.sum(axis=1, keepdims=True)
        if self.kind == "sigmoid":
            return 1.0 / (1.0 + np.exp(-z))
        return z


class RidgeSolver:
    """Ridge regression of many targets on one design, for a grid of penalties, in closed form.

    The raw Gram matrix and column sums of the standardised train rows are computed once; a target
    fitted on a subset of rows (the position 25 steps ago exists only from step 25) subtracts the
    excluded rows' share, centres, and solves through one eigendecomposition for every penalty.
    """

    def __init__(self, x: np.ndarray) -> None:
        self.x = np.asarray(x, dtype=np.float64)
        self.gram = self.x.T @ self.x
        self.sums = self.x.sum(axis=0)
        self._eig: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray, int]] = {}

    def _decomposition(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        key = np.packbits(rows).tobytes()
        if key not in self._eig:
            out = self.x[~rows]
            gram, sums, n = self.gram - out.T @ out, self.sums - out.sum(axis=0), int(rows.sum())
            mean = sums / max(n, 1)
            centred = gram - n * np.outer(mean, mean)
            vals, vecs = np.linalg.eigh(centred)
            self._eig[key] = (np.clip(vals, 0.0, None), vecs, mean, n)
        return self._eig[key]

    def fit(self, y: np.ndarray, rows: np.ndarray, x_val: np.ndarray, y_val: np.ndarray, rows_val: np.ndarray,
            penalties: Sequence[float] = RIDGE_PENALTIES) -> LinearFit:
        """The ridge fit of ``y`` on the train rows ``rows`` whose penalty gives the best val R²."""
        rows = rows.astype(bool)
        vals, vecs, mean, n = self._decomposition(rows)
        ybar = y[rows].mean(axis=0)
        xty = (self.x[rows] - mean).T @ (y[rows] - ybar)  # [D, d]
        proj = vecs.T @ xty
        xv = (x_val[rows_val] - mean) @ vecs
        yv = y_val[rows_val]
        sst = ((yv - ybar) ** 2).sum()
        best: tuple[float, float, np.ndarray] | None = None
        for p in penalties:
            alpha = p * max(n, 1)
            coef = proj / (vals + alpha)[:, None]
            sse = ((xv @ coef + ybar - yv) ** 2).sum()
            score = 1.0 - sse / sst if sst > 0 else -sse
            if best is None or score > best[0] + 1e-12:
                best = (score, p, coef)
        assert best is not None
        weight = vecs @ best[2]
        return LinearFit(weight, ybar - mean @ weight, best[1], "ridge")


def _class_weights(y: np.ndarray, k: int) -> np.ndarray:
    counts = np.bincount(y, minlength=k).astype(np.float64)
    present = counts > 0
    w = np.zeros(k)
    w[present] = len(y) / (present.sum() * counts[present])
    return w


def fit_logistic(target: Target, x: np.ndarray, y: np.ndarray, valid: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
                 valid_val: np.ndarray, penalties: Sequence[float] = LOGISTIC_PENALTIES, max_iter: int = 50) -> LinearFit:
    """L2 logistic regression (softmax over classes, or a sigmoid per map cell) with the penalty
    whose val balanced accuracy (IoU for a map) is best."""
    import torch

    from embodied_aux.decode.scores import PRIMARY, STATISTICS, episode_sums, predict_classes

    classify = target.kind == "classification"
    xt = torch.as_tensor(x, dtype=torch.float64)
    if classify:
        rows = valid.astype(bool)
        xt = xt[torch.as_tensor(rows)]
        labels = torch.as_tensor(y[rows, 0].astype(np.int64))
        out_dim = target.classes
        cw = torch.as_tensor(_class_weights(labels.numpy(), out_dim))
    else:
        cells = torch.as_tensor(valid.astype(np.float64))
        labels_f = torch.as_tensor(y.astype(np.float64))
        out_dim = y.shape[1]
    w = torch.zeros(xt.shape[1], out_dim, dtype=torch.float64, requires_grad=True)
    b = torch.zeros(out_dim, dtype=torch.float64, requires_grad=True)
    if classify:
        with torch.no_grad():
            freq = torch.bincount(labels, minlength=out_dim).double() + 1.0
            b.copy_(torch.log(freq / freq.sum()))
    else:
        with torch.no_grad():
            p = ((labels_f * cells).sum(0) + 1.0) / (cells.sum(0) + 2.0)
            b.copy_(torch.log(p / (1 - p)))
    best: tuple[float, float, np.ndarray, np.ndarray] | None = None
    episode_val = np.zeros(len(x_val), dtype=np.int64)
    for penalty in penalties:
        opt = torch.optim.LBFGS([w, b], max_iter=max_iter, line_search_fn="strong_wolfe", tolerance_grad=1e-6)

        def closure() -> torch.Tensor:
            opt.zero_grad()
            z = xt @ w + b
            if classify:
                loss = torch.nn.functional.cross_entropy(z, labels, weight=cw)
            else:
                bce = torch.nn.functional.binary_cross_entropy_with_logits(z, labels_f, reduction="none")
                loss = (bce * cells).sum() / cells.sum().clamp(min=1.0)
            loss = loss + 0.5 * penalty * (w * w).sum()
            loss.backward()
            return loss

        opt.step(closure)
        fit = LinearFit(w.detach().numpy().copy(), b.detach().numpy().copy(), penalty, "softmax" if classify else "sigmoid")
        sums = episode_sums(target, predict_classes(target, fit.predict(x_val)), y_val, valid_val, episode_val, 1)
        score = float(STATISTICS[PRIMARY[target.kind]](sums[PRIMARY[target.kind]][0]))
        score = score if np.isfinite(score) else -np.inf
        if best is None or score > best[0] + 1e-12:
            best = (score, penalty, fit.weight, fit.bias)
    assert best is not None
    return LinearFit(best[2], best[3], best[1], "softmax" if classify else "sigmoid")


def constant_predictions(target: Target, y_train: np.ndarray, valid_train: np.ndarray, n: int) -> np.ndarray:
    """The constant predictor's output for ``n`` steps: train mean, majority class, majority per cell."""
    if target.kind == "regression":
        return np.repeat(y_train[valid_train.astype(bool)].mean(axis=0)[None, :], n, axis=0)
    if target.kind == "classification":
        labels = y_train[valid_train.astype(bool), 0].astype(np.int64)
        return np.full(n, int(np.bincount(labels, minlength=target.classes).argmax()) if labels.size else 0)
    cells = valid_train.astype(bool)
    share = (y_train.astype(bool) & cells).sum(axis=0) / np.maximum(cells.sum(axis=0), 1)
    return np.repeat((share > 0.5)[None, :], n, axis=0)


def fit_mlp(targets: Sequence[Target], x: np.ndarray, ys: dict[str, np.ndarray], valids: dict[str, np.ndarray], x_val: np.ndarray,
            ys_val: dict[str, np.ndarray], valids_val: dict[str, np.ndarray], seed: int = 0,
            weight_decays: Sequence[float] = MLP_WEIGHT_DECAYS, hidden: int = MLP_HIDDEN, epochs: int = MLP_EPOCHS,
            batch_size: int = 256) -> Any:
    """The MLP decoder (module docstring): returns ``predict(x) -> {target: predictions}`` (regression
    values, class indices, map cells) of the weight decay and epoch with the lowest val loss."""
    import torch
    from torch import nn

    x = np.asarray(x, dtype=np.float32)
    stats = {t.name: (ys[t.name][valids[t.name].astype(bool)].mean(0), ys[t.name][valids[t.name].astype(bool)].std(0) + 1e-6)
             for t in targets if t.kind == "regression"}
    weights = {t.name: torch.as_tensor(_class_weights(ys[t.name][valids[t.name].astype(bool), 0].astype(np.int64), t.classes),
                                       dtype=torch.float32) for t in targets if t.kind == "classification"}
    dims = {t.name: (ys[t.name].shape[1] if t.kind != "classification" else t.classes) for t in targets}

    def tensors(xs: np.ndarray, yd: dict[str, np.ndarray], vd: dict[str, np.ndarray]) -> tuple[Any, dict[str, Any], dict[str, Any]]:
        ty, tv = {}, {}
        for t in targets:
            v = yd[t.name]
            if t.kind == "regression":
                v = (v - stats[t.name][0]) / stats[t.name][1]
            ty[t.name] = torch.as_tensor(v[:, 0].astype(np.int64) if t.kind == "classification" else v.astype(np.float32))
            tv[t.name] = torch.as_tensor(vd[t.name].astype(np.float32))
        return torch.as_tensor(np.asarray(xs, dtype=np.float32)), ty, tv

    xt, yt, vt = tensors(x, ys, valids)
    xv, yv, vv = tensors(x_val, ys_val, valids_val)

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.trunk = nn.Sequential(nn.Linear(x.shape[1], hidden), nn.ReLU())
            self.heads = nn.ModuleDict({name: nn.Linear(hidden, d) for name, d in dims.items()})

        def forward(self, inp: Any) -> dict[str, Any]:
            h = self.trunk(inp)
            return {name: head(h) for name, head in self.heads.items()}

    def loss_of(out: dict[str, Any], yb: dict[str, Any], vb: dict[str, Any]) -> Any:
        total = torch.zeros(())
        for t in targets:
            z, y, v = out[t.name], yb[t.name], vb[t.name]
            if t.kind == "regression":
                per = ((z - y) ** 2).mean(dim=1)
                total = total + (per * v).sum() / v.sum().clamp(min=1.0)
            elif t.kind == "classification":
                per = nn.functional.cross_entropy(z, y, weight=weights[t.name], reduction="none")
                total = total + (per * v).sum() / v.sum().clamp(min=1.0)
            else:
                per = nn.functional.binary_cross_entropy_with_logits(z, y, reduction="none")
                total = total + (per * v).sum() / v.sum().clamp(min=1.0)
        return total

    best: tuple[float, dict[str, Any]] | None = None
    gen = torch.Generator().manual_seed(seed)
    for wd in weight_decays:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = Net()
        opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=wd)
        stale = 0
        local_best = np.inf
        for _ in range(epochs):
            net.train()
            order = torch.randperm(len(xt), generator=gen)
            for i in range(0, len(order), batch_size):
                idx = order[i:i + batch_size]
                opt.zero_grad()
                loss = loss_of(net(xt[idx]), {k: v[idx] for k, v in yt.items()}, {k: v[idx] for k, v in vt.items()})
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                val = float(loss_of(net(xv), yv, vv))
            val = val if np.isfinite(val) else np.inf
            if best is None or val < local_best - 1e-6:
                local_best, stale = val, 0
                if best is None or val <= best[0]:
                    best = (val, {k: v.detach().clone() for k, v in net.state_dict().items()})
            else:
                stale += 1
                if stale >= MLP_PATIENCE:
                    break
    assert best is not None
    final = Net()
    final.load_state_dict(best[1])
    final.eval()

    def predict(xs: np.ndarray) -> dict[str, np.ndarray]:
        with torch.no_grad():
            out = final(torch.as_tensor(np.asarray(xs, dtype=np.float32)))
        preds: dict[str, np.ndarray] = {}
        for t in targets:
            z = out[t.name].numpy().astype(np.float64)
            if t.kind == "regression":
                preds[t.name] = z * stats[t.name][1] + stats[t.name][0]
            elif t.kind == "classification":
                preds[t.name] = z.argmax(axis=1)
            else:
                preds[t.name] = z > 0.0
        return preds

    return predict
