"""The training unroll of :class:`dancejax.nn.cell.DanceModel` as a pure function with its
own VJP: the backward scan carries only the gate gradients, and each weight's gradient
is one large matrix product after it.

Reverse-mode autodiff of ``lax.scan`` accumulates every weight's gradient inside the
backward loop: per step and per kernel a rank-B update of a kernel-sized accumulator
(B = 32 rows: a small product that reads and writes the whole kernel, 31 MB a step for the
thesis network). Here the backward scan instead recomputes each step (cheap next to that)
and takes its VJP with the weights held constant, so it returns only the cotangents of
the state, of the step's inputs and of every product's output ``dZ`` (obtained as the
cotangent of a zero added to each product: ``Z = x W + b + eps``). After the scan, for
each kernel ``dW = sum_t x_t^T dZ_t`` is one ``(I, T*B) @ (T*B, O)`` product and
``db = sum_t dZ_t``.

The forward is the same arithmetic as :meth:`DanceModel.step` in the same order, so the
values are those of ``dancejax.nn.unroll.unroll(..., backward="autodiff")``;
``tests/nn/test_recurrence`` checks values and gradients against it on every preset's
structure, with and without teacher forcing and dropout, and against finite differences
(``jax.test_util.check_grads``).

Shapes: T steps, B batch, J joints; ``w`` the recurrence's parameters (``lstm_a``,
``lstm_b``, ``head`` and, with FiLM, ``film_a``/``film_b``: pure dicts as
:func:`dancejax.nn.cell.split` makes them).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dancejax.motion import quat

Array = jax.Array
LSTMState = tuple[tuple[Array, Array], ...]  # one (c, h) pair per layer, each (B, H)


class Carry(NamedTuple):
    """LSTM states of both stacks: one ``(c, h)`` pair per layer, each ``(B, H)``. Here,
    below :mod:`dancejax.nn.cell` (which names it too), so that both can use it."""

    a: LSTMState  # stack A, H = lstm_a_size
    b: LSTMState  # stack B, H = lstm_b_size

# Per-step inputs that carry a gradient; the rest (masks) are booleans.
_DIFF_KEYS = ("emb", "gt", "gt_root")


class Static(NamedTuple):
    """What the unroll's structure depends on (hashable: a ``nondiff_argnums`` value)."""

    conditioning: str  # "none", "input", "every_layer" or "film"
    num_joints: int
    travels: bool  # config.predict_root
    dropout: float  # rate on stack A's output (0 = none)
    training: bool  # gt and mask are in the per-step inputs


@jax.custom_vjp
def _replay(x: Array, h: Array, wi: Array, wh: Array, z: Array) -> Array:
    """``z``, a saved ``x @ wi + h @ wh (+ b)``, returned without computing it; its VJP is
    that of the product with respect to ``x`` and ``h`` (the weights' and ``z``'s
    cotangents are not needed: weight gradients come from ``eps``)."""
    return z


def _replay_fwd(x, h, wi, wh, z):
    return z, (wi, wh)


def _replay_bwd(res, dz):
    wi, wh = res
    return dz @ wi.T, (None if wh is None else dz @ wh.T), None, None, None


_replay.defvjp(_replay_fwd, _replay_bwd)


class _Products:
    """How :func:`step` gets its large products (the LSTM pre-activations and the head):
    computed (and kept in ``out``), or, given ``saved`` (the forward's ``out`` of this
    step), replayed from it, so that the backward scan differentiates the step without
    computing any product forwards again."""

    def __init__(self, saved: list | None = None):
        self.saved, self.out, self._i = saved, [], 0

    def __call__(self, x: Array, wi: Array, h: Array | None = None,
                 wh: Array | None = None, b: Array | None = None) -> Array:
        if self.saved is not None:
            z = _replay(x, h, wi, wh, self.saved[self._i])
            self._i += 1
            return z
        z = x @ wi if h is None else x @ wi + (h @ wh + b)
        if h is None:
            z = z + b
        self.out.append(z)
        return z


def _cell(p: dict, state: tuple[Array, Array], x: Array, eps: Array | None,
          products: _Products) -> tuple[tuple[Array, Array], Array]:
    """flax's ``OptimizedLSTMCell`` (gates i, f, g, o), with ``eps`` added to its
    pre-activations ``(B, 4H)``."""
    c, h = state
    z = products(x, p["dense_i"]["kernel"], h, p["dense_h"]["kernel"], p["dense_h"]["bias"])
    if eps is not None:
        z = z + eps
    i, f, g, o = jnp.split(z, 4, axis=-1)
    new_c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    new_h = jax.nn.sigmoid(o) * jnp.tanh(new_c)
    return (new_c, new_h), new_h


def _linear(p: dict, x: Array, eps: Array | None) -> Array:
    y = x @ p["kernel"] + p["bias"]
    return y if eps is None else y + eps


def _stack(s: Static, cells: dict, films: dict | None, states, h: Array, g: Array | None,
           eps: dict | None, first: bool, lin: list, products: _Products
           ) -> tuple[Array, list]:
    """One LSTM stack (as ``DanceModel._stack``); appends each product's inputs to
    ``lin``."""
    new = []
    for k in range(len(states)):
        if s.conditioning == "every_layer" and (k > 0 or not first):
            h = jnp.concatenate([h, g], axis=-1)
        lin.append({"x": h, "h": states[k][1]})
        state, h = _cell(cells[k], states[k], h, None if eps is None else eps["cell"][k],
                         products)
        if s.conditioning == "film":
            lin.append({"g": g})
            scale, shift = jnp.split(_linear(films[k], g, None if eps is None
                                             else eps["film"][k]), 2, axis=-1)
            h = h * (1.0 + scale) + shift
        new.append(state)
    return h, new


def step(s: Static, w: dict, g: Array | None, state, x: dict, eps: dict | None,
         products: _Products | None = None):
    """One frame: ``(new_state, (pose (B, J, 4), root (B, 5) or ()), lin)``.

    ``state = (Carry, prev_pred (B, J, 4), prev_root (B, 3) or ())``; ``x``: ``emb (B, E)``
    and, in training, ``gt``, ``mask`` (and ``gt_root``), with dropout ``keep (B, H)``;
    ``lin``: the inputs of every product, in the order :func:`weight_grads` reads them;
    ``products``: see :class:`_Products` (default: computed).
    """
    products = _Products() if products is None else products

    lstm, prev_pred, prev_root = state
    fed, fed_root = prev_pred, prev_root
    if s.training:
        fed = jnp.where(x["mask"][:, None, None], x["gt"], prev_pred)
        if s.travels:
            fed_root = jnp.where(x["mask"][:, None], x["gt_root"], prev_root)
    b = fed.shape[0]
    parts = [x["emb"], fed.reshape(b, -1)]
    if s.travels:
        parts.append(fed_root)
    if s.conditioning in ("input", "every_layer"):
        parts.append(g)
    h = jnp.concatenate(parts, axis=-1)
    lin: list = []
    ea = None if eps is None else eps["a"]
    eb = None if eps is None else eps["b"]
    h, new_a = _stack(s, w["lstm_a"], w.get("film_a"), lstm.a, h, g, ea, True, lin, products)
    if "keep" in x:
        h = jnp.where(x["keep"], h / (1.0 - s.dropout), 0.0)
    h, new_b = _stack(s, w["lstm_b"], w.get("film_b"), lstm.b, h, g, eb, False, lin,
                      products)
    if s.conditioning == "every_layer":
        h = jnp.concatenate([h, g], axis=-1)
    lin.append({"x": h})
    out = products(h, w["head"]["kernel"], b=w["head"]["bias"])
    if eps is not None:
        out = out + eps["head"]
    pose_dim = s.num_joints * 4
    pose = quat.normalize(out[:, :pose_dim].reshape(b, s.num_joints, 4))
    carry = Carry(a=tuple(new_a), b=tuple(new_b))
    if not s.travels:
        return (carry, pose, prev_root), (pose, ()), lin
    root = out[:, pose_dim:]
    return (carry, pose, root[:, :3]), (pose, root), lin


def _zero_eps(s: Static, w: dict, b: int) -> dict:
    """Zeros shaped like every product's output, for :func:`step`'s ``eps``."""
    def stack(cells, films):
        out = {"cell": [jnp.zeros((b, cells[k]["dense_h"]["kernel"].shape[1]))
                        for k in range(len(cells))]}
        if s.conditioning == "film":
            out["film"] = [jnp.zeros((b, films[k]["kernel"].shape[1]))
                           for k in range(len(films))]
        return out
    return {"a": stack(w["lstm_a"], w.get("film_a")), "b": stack(w["lstm_b"], w.get("film_b")),
            "head": jnp.zeros((b, w["head"]["kernel"].shape[1]))}


def _outer(x: Array, dz: Array) -> Array:
    """``sum_t x_t^T dz_t``: ``(T, B, I), (T, B, O) -> (I, O)``, one product."""
    return jnp.einsum("tbi,tbo->io", x, dz)


def weight_grads(s: Static, deps: dict, lin: list) -> dict:
    """The cotangent of ``w`` from the per-step product cotangents ``deps`` and inputs
    ``lin`` (both stacked over T), in ``w``'s structure."""
    lin = iter(lin)

    def stack(e):
        dc, df = {}, {}
        for k in range(len(e["cell"])):
            inp, dz = next(lin), e["cell"][k]
            dc[k] = {"dense_i": {"kernel": _outer(inp["x"], dz)},
                     "dense_h": {"kernel": _outer(inp["h"], dz), "bias": dz.sum((0, 1))}}
            if s.conditioning == "film":
                gin, dzf = next(lin)["g"], e["film"][k]
                df[k] = {"kernel": _outer(gin, dzf), "bias": dzf.sum((0, 1))}
        return dc, df

    out: dict[str, Any] = {}
    out["lstm_a"], fa = stack(deps["a"])
    out["lstm_b"], fb = stack(deps["b"])
    dz = deps["head"]
    out["head"] = {"kernel": _outer(next(lin)["x"], dz), "bias": dz.sum((0, 1))}
    if s.conditioning == "film":
        out["film_a"], out["film_b"] = fa, fb
    return out


def _forward(s: Static, w: dict, g, init, xs):
    def body(state, x):
        new, y, _ = step(s, w, g, state, x, None)
        return new, (y, state)
    final, (ys, states) = jax.lax.scan(body, init, xs)
    return (final, ys), states


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _scan(s: Static, w: dict, g, init, xs):
    return _forward(s, w, g, init, xs)[0]


def _scan_fwd(s, w, g, init, xs):
    """The forward scan, keeping per step its state, its products' results and their
    inputs (not a VJP closure: that would keep a copy of every weight per step)."""
    def body(state, x):
        products = _Products()
        new, y, lin = step(s, w, g, state, x, None, products)
        return new, (y, state, products.out, lin)

    final, (ys, states, zs, lin) = jax.lax.scan(body, init, xs)
    return (final, ys), (w, g, states, zs, lin, xs)


def _scan_bwd(s, res, ct):
    """Each step differentiated with the weights held constant and its products replayed
    from the forward (:class:`_Products`): only elementwise work and the transposed
    products run in the loop; the weight gradients are one product each after it."""
    w, g, states, zs, lin, xs = res
    d_final, d_ys = ct
    diff = {k: v for k, v in xs.items() if k in _DIFF_KEYS}
    rest = {k: v for k, v in xs.items() if k not in _DIFF_KEYS}
    b = xs["emb"].shape[1]

    def body(d_state, inp):
        state, xd, xn, z, dy = inp

        def f(state_, xd_, g_, eps_):
            new, y, _ = step(s, w, g_, state_, {**xn, **xd_}, eps_, _Products(z))
            return new, y

        _, vjp_fn = jax.vjp(f, state, xd, g, _zero_eps(s, w, b))
        d_prev, d_xd, d_g, d_eps = vjp_fn((d_state, dy))
        return d_prev, (d_xd, d_g, d_eps)

    d_init, (d_diff, d_gs, d_eps) = jax.lax.scan(
        body, d_final, (states, diff, rest, zs, d_ys), reverse=True)
    d_w = weight_grads(s, d_eps, lin)
    d_g = None if d_gs is None else jnp.sum(d_gs, axis=0)
    d_xs = {**d_diff, **{k: None for k in rest}}
    return d_w, d_g, d_init, d_xs


_scan.defvjp(_scan_fwd, _scan_bwd)


def unroll(s: Static, w: dict, g: Array | None, init, xs: dict):
    """``(final_state, ys)`` of :func:`step` over the T steps of ``xs`` (each leaf
    ``(T, ...)``), differentiated by the custom VJP above."""
    return _scan(s, w, g, init, xs)
