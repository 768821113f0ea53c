"""Decoders fitted on the train split, regularised on val, scored on test.

- **linear** (the primary decoder, as Alain & Bengio's linear probes and EmbCLIP's): ridge
  regression for regression targets, L2-regularised logistic regression for classes and map cells.
  Ridge is solved in closed form for the whole grid of penalties from one eigendecomposition of
  the train Gram matrix (exact, and far cheaper than a fit per penalty); the penalty with the best
  val R² wins. Logistic regression is full-batch L-BFGS in torch (convex, so it reaches the same
  optimum as scikit-learn's ``lbfgs`` solver), in the principal axes of that Gram matrix scaled by
  the objective's curvature (`logistic_path`), fitted from the strongest penalty to the weakest with
  warm starts; the penalty with the best val balanced accuracy (IoU for maps) wins. Classes are
  weighted inversely to their train frequency, so the decoder aims at balanced accuracy.
- **mlp** (secondary): one small network per representation and task, a shared hidden layer and a
  head per target, trained with AdamW on the sum of the targets' losses; its epoch (early
  stopping) is chosen on the val loss. More expressive than a linear read-out, so it needs the
  shuffled control task to mean anything (Hewitt & Liang 2019).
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
from typing import Any, Iterator, Sequence

import numpy as np

from embodied_aux.decode.targets import Target

__all__ = ["LOGISTIC_MAX_ITER", "LOGISTIC_PENALTIES", "LOGISTIC_TOLERANCE", "MLP_BATCH", "MLP_EPOCHS", "MLP_HIDDEN", "MLP_LR",
           "MLP_PATIENCE", "MLP_WEIGHT_DECAYS", "MLPHyper", "RIDGE_PENALTIES", "LinearFit", "Projection", "RidgeSolver", "Standardizer",
           "constant_predictions", "fit_logistic", "fit_mlp", "logistic_path", "rotate"]

#: ridge penalties, times the number of train steps (inputs standardised: the Gram's diagonal is ~ steps)
RIDGE_PENALTIES: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: logistic L2 penalties on the mean loss, strongest first (warm starts run down the path)
LOGISTIC_PENALTIES: tuple[float, ...] = (1e-1, 1e-2, 1e-3, 1e-4)
#: L-BFGS iterations per penalty at most, and the largest gradient entry (in the scaled principal axes) that ends a fit
LOGISTIC_MAX_ITER = 20
LOGISTIC_TOLERANCE = 1e-5
#: the MLP: hidden units, AdamW's (decoupled) weight decay, epochs at most, early-stopping patience (epochs), batch, learning rate.
#: One weight decay: at this learning rate a decay of 1e-2 shrinks the weights by 1e-5 a step, about 1 % over the thousand-odd
#: steps a fit takes, so a choice between 1e-4 and 1e-2 picked between two restarts rather than two regularisations (at twice
#: the cost); early stopping on the val loss is the regularisation
MLP_HIDDEN = 128
MLP_WEIGHT_DECAYS: tuple[float, ...] = (1e-2,)
MLP_EPOCHS = 30
MLP_PATIENCE = 4
MLP_BATCH = 256
MLP_LR = 1e-3


@dataclass(frozen=True)
class MLPHyper:
    """The MLP decoder's hyper-parameters (`fit_mlp`); the defaults are the module's ``MLP_*``."""

    weight_decays: tuple[float, ...] = MLP_WEIGHT_DECAYS
    hidden: int = MLP_HIDDEN
    epochs: int = MLP_EPOCHS
    batch_size: int = MLP_BATCH
    lr: float = MLP_LR
    patience: int = MLP_PATIENCE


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
    belief has (the memoryless control's 1568 numbers through the belief's 512).

    The components come from the eigendecomposition of the train rows' covariance, in torch and in
    float32 (only the top ``width`` are kept, which single precision resolves), or, with fewer rows
    than columns, of their Gram matrix (float64: it is small).
    """

    def __init__(self, x: np.ndarray, width: int | None = None) -> None:
        self.scale = Standardizer(x)
        self.basis: Any = None
        if width is not None and x.shape[1] > width:
            import torch

            if len(x) < x.shape[1]:  # fewer rows than columns: the components from the rows' Gram matrix (small; float64)
                z = torch.as_tensor(self.scale(x), dtype=torch.float64)
                vals, u = torch.linalg.eigh(z @ z.T)
                keep = torch.argsort(vals, descending=True)[:width]
                keep = keep[vals[keep] > 1e-9 * max(float(vals.max()), 1e-30)]
                self.basis = ((z.T @ u[:, keep]) / vals[keep].sqrt()[None, :]).float()
            else:
                z = torch.as_tensor(self.scale(x), dtype=torch.float32)
                _, vecs = torch.linalg.eigh(z.T @ z)
                self.basis = vecs.flip(1)[:, :width].contiguous()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        z = self.scale(x)
        if self.basis is None:
            return z
        import torch

        return (torch.as_tensor(z, dtype=torch.float32) @ self.basis).numpy()


@dataclass
class LinearFit:
    """A fitted linear decoder: ``x @ weight + bias`` (logistic: scores are probabilities)."""

    weight: np.ndarray
    bias: np.ndarray
    penalty: float
    kind: str = "ridge"

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch

        # in torch, on its threads (numpy's BLAS keeps its own: `embodied_aux.decode.run`)
        z = (torch.as_tensor(np.asarray(x, dtype=np.float64)) @ torch.as_tensor(self.weight)).numpy() + self.bias
        if self.kind == "softmax":
            z = z - z.max(axis=1, keepdims=True)
            e = np.exp(z)
            return e / e.sum(axis=1, keepdims=True)
        if self.kind == "sigmoid":
            return 1.0 / (1.0 + np.exp(-z))
        return z


class RidgeSolver:
    """Ridge regression of many targets on one design, for a grid of penalties, in closed form.

    The Gram matrix and column sums of the standardised train rows are computed once. On all the
    rows a fit solves through their eigendecomposition, which logistic regression needs anyway (it
    is what preconditions it: `fit_logistic`'s ``basis``), for every penalty at once; a target
    fitted on a subset of rows (the position 25 steps ago exists only from step 25) subtracts the
    excluded rows' share, centres, and solves by one Cholesky factorisation per penalty (several
    times cheaper than an eigendecomposition of each subset, and as exact). Both are kept per row
    set, so every target on the same rows shares them. Linear algebra runs in torch (float64), so
    it runs on the threads torch is given.
    """

    def __init__(self, x: np.ndarray) -> None:
        import torch

        self.x = torch.as_tensor(np.asarray(x, dtype=np.float64))
        self.gram = self.x.T @ self.x
        self.sums = self.x.sum(dim=0)
        self._eig: dict[bytes, tuple[Any, Any, Any, int]] = {}
        self._subsets: dict[bytes, tuple[Any, Any, int, dict[float, Any]]] = {}

    def _centred(self, rows: np.ndarray) -> tuple[Any, Any, int]:
        """(centred Gram [D, D], mean [D], n) of the rows ``rows``."""
        import torch

        gram, sums, n = self.gram, self.sums, int(rows.sum())
        if n < len(rows):
            out = self.x[torch.as_tensor(~rows)]
            gram, sums = gram - out.T @ out, sums - out.sum(dim=0)
        mean = sums / max(n, 1)
        return gram - n * torch.outer(mean, mean), mean, n

    def _decomposition(self, rows: np.ndarray) -> tuple[Any, Any, Any, int]:
        import torch

        key = np.packbits(rows).tobytes()
        if key not in self._eig:
            gram, mean, n = self._centred(rows)
            vals, vecs = torch.linalg.eigh(gram)
            self._eig[key] = (vals.clamp(min=0.0), vecs, mean, n)
        return self._eig[key]

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(variances [D], principal axes [D, D] as columns, mean [D]) of all the train rows."""
        vals, vecs, mean, n = self._decomposition(np.ones(self.x.shape[0], dtype=bool))
        return (vals / max(n, 1)).numpy(), vecs.numpy(), mean.numpy()

    def _subset_weights(self, rows: np.ndarray, xty: Any, alphas: Any) -> tuple[Any, Any]:
        """([penalties, D, d] ridge weights for the centred ``X' y`` of the subset ``rows``, mean [D]):
        one Cholesky factorisation of ``G_c + alpha I`` per penalty, kept per row set."""
        import torch

        key = np.packbits(rows).tobytes()
        if key not in self._subsets:
            gram, mean, n = self._centred(rows)
            self._subsets[key] = (gram, mean, n, {})
        gram, mean, _, factors = self._subsets[key]
        eye = torch.eye(gram.shape[0], dtype=gram.dtype)
        out = []
        for a in alphas.tolist():
            if a not in factors:
                factors[a] = torch.linalg.cholesky(gram + a * eye)
            out.append(torch.cholesky_solve(xty, factors[a]))
        return torch.stack(out), mean

    def fit(self, y: np.ndarray, rows: np.ndarray, x_val: np.ndarray, y_val: np.ndarray, rows_val: np.ndarray,
            penalties: Sequence[float] = RIDGE_PENALTIES) -> LinearFit:
        """The ridge fit of ``y`` on the train rows ``rows`` whose penalty gives the best val R².

        For each penalty ``p`` the coefficients minimise ``|X_c w - y_c|² + p n |w|²`` (X_c, y_c
        centred on the ``n`` rows; the intercept unpenalised): scikit-learn's ``Ridge(alpha=p * n)``.
        """
        import torch

        rows = np.asarray(rows, dtype=bool)
        n = int(rows.sum())
        yt = torch.as_tensor(np.asarray(y, dtype=np.float64))
        keep = torch.as_tensor(rows)
        ybar = yt[keep].mean(dim=0)
        yc = (yt - ybar) * keep[:, None]  # centred on the rows, 0 elsewhere: X' y_c = X_c' y_c
        xty = (yc.T @ self.x).T  # [D, d] (the product with the few columns first: faster)
        alphas = torch.as_tensor([float(p) * max(n, 1) for p in penalties], dtype=torch.float64)
        if n == len(rows):
            vals, vecs, mean, _ = self._decomposition(rows)
            weights = vecs @ ((vecs.T @ xty)[None] / (vals[None, :, None] + alphas[:, None, None]))  # [penalties, D, d]
        else:
            weights, mean = self._subset_weights(rows, xty, alphas)
        d = yt.shape[1]
        xv = torch.as_tensor(np.asarray(x_val, dtype=np.float64)[rows_val]) - mean
        yv = torch.as_tensor(np.asarray(y_val, dtype=np.float64)[rows_val])
        pred = (weights.permute(0, 2, 1).reshape(-1, xv.shape[1]) @ xv.T).reshape(len(alphas), d, -1)  # [penalties, d, val]
        sse = ((pred + ybar[None, :, None] - yv.T[None]) ** 2).sum(dim=(1, 2))
        sst = float(((yv - ybar) ** 2).sum())
        best: tuple[float, float, Any] | None = None
        for p, e, w in zip(penalties, sse.tolist(), weights):
            score = 1.0 - e / sst if sst > 0 else -e
            if best is None or score > best[0] + 1e-12:
                best = (score, p, w)
        assert best is not None
        weight = best[2]
        return LinearFit(weight.numpy(), (ybar - mean @ weight).numpy(), best[1], "ridge")


def _class_weights(y: np.ndarray, k: int) -> np.ndarray:
    counts = np.bincount(y, minlength=k).astype(np.float64)
    present = counts > 0
    w = np.zeros(k)
    w[present] = len(y) / (present.sum() * counts[present])
    return w


def fit_logistic(target: Target, x: np.ndarray, y: np.ndarray, valid: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
                 valid_val: np.ndarray, penalties: Sequence[float] = LOGISTIC_PENALTIES, *,
                 basis: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, max_iter: int = LOGISTIC_MAX_ITER,
                 tolerance: float = LOGISTIC_TOLERANCE, rotated: Any = None) -> LinearFit:
    """L2 logistic regression (softmax over classes, or a sigmoid per map cell) with the penalty
    whose val balanced accuracy (IoU for a map) is best, along `logistic_path` (``rotated``: there)."""
    from embodied_aux.decode.scores import PRIMARY, STATISTICS, episode_sums, predict_classes

    best: tuple[float, LinearFit] | None = None
    episode_val = np.zeros(len(x_val), dtype=np.int64)
    for fit in logistic_path(target, x, y, valid, penalties, basis=basis, max_iter=max_iter, tolerance=tolerance, rotated=rotated):
        sums = episode_sums(target, predict_classes(target, fit.predict(x_val)), y_val, valid_val, episode_val, 1)
        score = float(STATISTICS[PRIMARY[target.kind]](sums[PRIMARY[target.kind]][0]))
        score = score if np.isfinite(score) else -np.inf
        if best is None or score > best[0] + 1e-12:
            best = (score, fit)
    assert best is not None
    return best[1]


def logistic_path(target: Target, x: np.ndarray, y: np.ndarray, valid: np.ndarray, penalties: Sequence[float] = LOGISTIC_PENALTIES,
                  *, basis: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, max_iter: int = LOGISTIC_MAX_ITER,
                  tolerance: float = LOGISTIC_TOLERANCE, precondition: bool = True, dtype: Any = None,
                  history_size: int = 20, rotated: Any = None) -> Iterator[LinearFit]:
    """The L2 logistic fit at each penalty, strongest first, each warm-started from the last.

    For each penalty ``p`` it minimises the (class-weighted, or scored-cell) mean cross-entropy plus
    ``p / 2 |w|²`` (the bias unpenalised): scikit-learn's ``LogisticRegression(C=1 / (p n))`` up to
    the class weights' normalisation. L-BFGS runs in the principal axes of the train rows (``basis``,
    `RidgeSolver.basis`; computed here when not given), each axis scaled by ``(var / 4 + p) ** -0.5``,
    the inverse square root of the objective's curvature along it: the rotation leaves the L2 penalty
    and so the optimum unchanged, and the scaling evens out the curvature, so L-BFGS converges in
    fewer iterations along the belief's many low-variance directions. A fit stops when the largest
    gradient entry in the scaled axes falls below ``tolerance`` or after ``max_iter`` iterations.
    float32 unless ``dtype`` says; ``precondition=False`` runs in the raw coordinates (for comparison).
    ``rotated``: ``x`` already in those axes (`rotate`, in ``dtype``), as every target on the same
    rows shares it; ``x`` is then not read.
    """
    import torch

    classify = target.kind == "classification"
    dtype = torch.float32 if dtype is None else dtype
    if rotated is None:
        x = np.asarray(x, dtype=np.float64)
    if not precondition:
        d = x.shape[1]
        basis = (np.ones(d), np.eye(d), np.zeros(d))
    elif basis is None:
        basis = RidgeSolver(x).basis()
    var, axes, mean = basis
    z = rotate(x, basis, dtype) if rotated is None else rotated
    # The loss and its gradient by hand, with the outputs first ([outputs, rows]): for the few outputs
    # of a class target, the products W' Z' and G' Z run several times faster than Z W and Z' G.
    if classify:
        rows = np.asarray(valid, dtype=bool)
        z = z[torch.as_tensor(rows)]
        labels = torch.as_tensor(y[rows, 0].astype(np.int64))
        out_dim = target.classes
        cw = torch.as_tensor(_class_weights(labels.numpy(), out_dim))
        row_weight = (cw[labels] / cw[labels].sum()).to(dtype)  # [rows]: the weighted mean's weights
        onehot = torch.nn.functional.one_hot(labels, out_dim).T.to(dtype)  # [outputs, rows]
        freq = torch.bincount(labels, minlength=out_dim).double() + 1.0
        bias = torch.log(freq / freq.sum())
    else:
        cells_t = torch.as_tensor(np.asarray(valid, dtype=np.float64).T).to(dtype).contiguous()  # [outputs, rows]
        labels_t = torch.as_tensor(np.asarray(y, dtype=np.float64).T).to(dtype).contiguous()
        out_dim = y.shape[1]
        p0 = ((labels_t.double() * cells_t).sum(1) + 1.0) / (cells_t.double().sum(1) + 2.0)
        bias = torch.log(p0 / (1 - p0))
        cells_t = cells_t / cells_t.sum().clamp(min=1.0)  # the mean over scored cells
    zt = z.T
    var_t = torch.as_tensor(var, dtype=torch.float64)
    coef = torch.zeros(out_dim, z.shape[1], dtype=torch.float64)  # [outputs, D]: the weights in the principal axes
    kind = "softmax" if classify else "sigmoid"

    for penalty in penalties:
        # [1, D]: each axis's weights scaled by the inverse square root of the objective's curvature along it, var / 4 + p
        # (a logit's cross-entropy has curvature p (1 - p) <= 1/4; a per-output estimate from the last fit converged slower)
        scale = (var_t[None, :] / 4.0 + penalty).rsqrt() if precondition else torch.ones_like(var_t)[None, :]
        s_ = scale.to(dtype)
        u = (coef / scale).to(dtype)
        b = bias.to(dtype)
        opt = torch.optim.LBFGS([u, b], max_iter=max_iter, line_search_fn="strong_wolfe", tolerance_grad=tolerance,
                                tolerance_change=1e-9, history_size=history_size)

        def closure() -> torch.Tensor:
            w = s_ * u
            logits = w @ zt + b[:, None]  # [outputs, rows]
            if classify:
                logp = torch.log_softmax(logits, dim=0)
                loss = -(logp * onehot).sum(0) @ row_weight
                g = (logp.exp() - onehot) * row_weight[None, :]
            else:
                loss = ((torch.nn.functional.softplus(logits) - labels_t * logits) * cells_t).sum()
                g = (torch.sigmoid(logits) - labels_t) * cells_t
            u.grad = (g @ z + penalty * w) * s_
            b.grad = g.sum(1)
            return loss + 0.5 * penalty * (w * w).sum()

        with torch.no_grad():
            opt.step(closure)
        coef, bias = u.double() * scale, b.double()
        weight = (torch.as_tensor(axes) @ coef.T).numpy()
        yield LinearFit(weight, bias.numpy() - mean @ weight, penalty, kind)


def rotate(x: np.ndarray, basis: tuple[np.ndarray, np.ndarray, np.ndarray], dtype: Any = None) -> Any:
    """The rows of ``x`` centred and in the principal axes of ``basis`` (`RidgeSolver.basis`), as
    `logistic_path` fits in them (float32 unless ``dtype`` says)."""
    import torch

    _, axes, mean = basis
    dtype = torch.float32 if dtype is None else dtype
    # in the fit's own precision: a float64 product rounded to float32 afterwards costs twice as much for nothing
    return (torch.as_tensor(np.asarray(x, dtype=np.float64)) - torch.as_tensor(mean)).to(dtype) @ torch.as_tensor(axes).to(dtype)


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
            hyper: MLPHyper = MLPHyper()) -> Any:
    """The MLP decoder (module docstring): returns ``predict(x) -> {target: predictions}`` (regression
    values, class indices, map cells) of the epoch (and weight decay, when ``hyper`` gives several)
    with the lowest val loss.

    The loss is the sum over targets of each target's mean over its scored steps (cells): squared
    error averaged over the standardised dimensions, class-weighted cross-entropy, or binary
    cross-entropy per cell. The heads are one linear layer whose outputs are sliced per target, and
    the regression and map losses are computed for all such targets at once.
    """
    import torch
    from torch import nn

    weight_decays, hidden, epochs, batch_size, lr, patience = (hyper.weight_decays, hyper.hidden, hyper.epochs,
                                                               hyper.batch_size, hyper.lr, hyper.patience)
    x = np.asarray(x, dtype=np.float32)
    stats = {t.name: (ys[t.name][valids[t.name].astype(bool)].mean(0), ys[t.name][valids[t.name].astype(bool)].std(0) + 1e-6)
             for t in targets if t.kind == "regression"}
    weights = {t.name: torch.as_tensor(_class_weights(ys[t.name][valids[t.name].astype(bool), 0].astype(np.int64), t.classes),
                                       dtype=torch.float32) for t in targets if t.kind == "classification"}
    dims = {t.name: (ys[t.name].shape[1] if t.kind != "classification" else t.classes) for t in targets}
    offsets = np.concatenate([[0], np.cumsum(list(dims.values()))]).astype(int)
    cols = {t.name: (int(offsets[i]), int(offsets[i + 1])) for i, t in enumerate(targets)}
    reg = [t for t in targets if t.kind == "regression"]
    maps = [t for t in targets if t.kind == "map"]
    classes = [t for t in targets if t.kind == "classification"]
    reg_cols = torch.as_tensor(np.concatenate([np.arange(*cols[t.name]) for t in reg]) if reg else np.zeros(0, int))
    map_cols = torch.as_tensor(np.concatenate([np.arange(*cols[t.name]) for t in maps]) if maps else np.zeros(0, int))

    def grouping(group: list[Target], mean: bool) -> Any:
        """[columns, targets]: sums (or means, ``mean``) each target's columns of a group."""
        out = np.zeros((sum(dims[t.name] for t in group), len(group)), dtype=np.float32)
        at = 0
        for j, t in enumerate(group):
            out[at:at + dims[t.name], j] = 1.0 / dims[t.name] if mean else 1.0
            at += dims[t.name]
        return torch.as_tensor(out)

    reg_avg, map_sum = grouping(reg, True), grouping(maps, False)

    def tensors(xs: np.ndarray, yd: dict[str, np.ndarray], vd: dict[str, np.ndarray]) -> tuple[Any, ...]:
        empty = np.zeros((len(xs), 0), dtype=np.float32)
        y_reg = np.concatenate([((yd[t.name] - stats[t.name][0]) / stats[t.name][1]) for t in reg], axis=1) if reg else empty
        v_reg = np.stack([vd[t.name].astype(np.float32) for t in reg], axis=1) if reg else empty
        y_map = np.concatenate([yd[t.name] for t in maps], axis=1) if maps else empty
        v_map = np.concatenate([vd[t.name] for t in maps], axis=1) if maps else empty
        labels = {t.name: (torch.as_tensor(yd[t.name][:, 0].astype(np.int64)), torch.as_tensor(vd[t.name].astype(np.float32)))
                  for t in classes}
        f32 = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
        return f32(xs), f32(y_reg), f32(v_reg), f32(y_map), f32(v_map), labels

    train = tensors(x, ys, valids)
    val = tensors(x_val, ys_val, valids_val)

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.trunk = nn.Sequential(nn.Linear(x.shape[1], hidden), nn.ReLU())
            heads = [nn.Linear(hidden, d) for d in dims.values()]  # initialised as separate heads, then joined
            self.head = nn.Linear(hidden, int(offsets[-1]))
            with torch.no_grad():
                self.head.weight.copy_(torch.cat([h.weight for h in heads]))
                self.head.bias.copy_(torch.cat([h.bias for h in heads]))

        def forward(self, inp: Any) -> Any:
            return self.head(self.trunk(inp))

    def loss_of(out: Any, part: tuple[Any, ...], idx: Any = None) -> Any:
        xs_, y_reg, v_reg, y_map, v_map, labels = part
        if idx is not None:
            y_reg, v_reg, y_map, v_map = y_reg[idx], v_reg[idx], y_map[idx], v_map[idx]
        total = torch.zeros(())
        if reg:
            per = ((out[:, reg_cols] - y_reg) ** 2) @ reg_avg  # [B, targets]: each target's mean over its dimensions
            total = total + ((per * v_reg).sum(0) / v_reg.sum(0).clamp(min=1.0)).sum()
        if maps:
            bce = nn.functional.binary_cross_entropy_with_logits(out[:, map_cols], y_map, reduction="none")
            total = total + (((bce * v_map).sum(0) @ map_sum) / (v_map.sum(0) @ map_sum).clamp(min=1.0)).sum()
        for t in classes:
            y, v = labels[t.name]
            if idx is not None:
                y, v = y[idx], v[idx]
            lo, hi = cols[t.name]
            per = nn.functional.cross_entropy(out[:, lo:hi], y, weight=weights[t.name], reduction="none")
            total = total + (per * v).sum() / v.sum().clamp(min=1.0)
        return total

    xt, xv = train[0], val[0]
    best: tuple[float, dict[str, Any]] | None = None
    gen = torch.Generator().manual_seed(seed)
    for wd in weight_decays:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = Net()
        opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=wd)
        stale = 0
        local_best = np.inf
        for _ in range(epochs):
            net.train()
            order = torch.randperm(len(xt), generator=gen)
            for i in range(0, len(order), batch_size):
                idx = order[i:i + batch_size]
                opt.zero_grad()
                loss = loss_of(net(xt[idx]), train, idx)
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                score = float(loss_of(net(xv), val))
            score = score if np.isfinite(score) else np.inf
            if best is None or score < local_best - 1e-6:
                local_best, stale = score, 0
                if best is None or score <= best[0]:
                    best = (score, {k: v.detach().clone() for k, v in net.state_dict().items()})
            else:
                stale += 1
                if stale >= patience:
                    break
    assert best is not None
    final = Net()
    final.load_state_dict(best[1])
    final.eval()

    def predict(xs: np.ndarray) -> dict[str, np.ndarray]:
        with torch.no_grad():
            out = final(torch.as_tensor(np.asarray(xs, dtype=np.float32))).numpy().astype(np.float64)
        preds: dict[str, np.ndarray] = {}
        for t in targets:
            z = out[:, slice(*cols[t.name])]
            if t.kind == "regression":
                preds[t.name] = z * stats[t.name][1] + stats[t.name][0]
            elif t.kind == "classification":
                preds[t.name] = z.argmax(axis=1)
            else:
                preds[t.name] = z > 0.0
        return preds

    return predict
