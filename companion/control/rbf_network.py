"""Adaptive radial-basis-function networks (paper Eqs. 24-27, 32, 46-48, 54).

``h_j(X) = exp(-||X - c_j||^2 / b_j^2)`` (Eq. 25) and the output ``W_hat^T h(X)``
(Eq. 26 / 46). The paper's adaptive laws (Eq. 32 and 54) are written for the weight error
``W_tilde``; they are read here as laws for the *estimated* weights (paper-notes
erratum 4). With this package's error sign (``e = actual - desired``, see
``sliding_mode``) both read

    W_hat_dot = -Gamma * h(X) * (g * s)^T - sigma * Gamma * W_hat

where ``g * s`` is the sliding variable seen through the channel's input gain
(``cos(phi) cos(theta) / m`` for altitude, Eq. 32) and ``sigma`` is an optional
leakage (sigma-modification; 0 = as printed). Beyond the paper, for a scheme that works:

* inputs are normalised, ``X_n = (X - offset) / scale``, so they land in the range of
  the centres;
* an optional bias unit (``h_0 = 1``) lets the network learn a constant offset quickly;
* the weights are kept in a ball ``||W_hat||_F <= max_weight_norm`` by projection;
* no adaptation while ``|s|`` is inside a small dead zone (noise must not drive learning).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

FloatArray = np.ndarray


def diagonal_centres(values: list[float] | tuple[float, ...], input_count: int) -> FloatArray:
    """Centres ``c_j = v_j * [1, ..., 1]``: Table 1's ``c = [-2 -1 0 1 2]`` layout."""
    return np.outer(np.asarray(values, dtype=float), np.ones(input_count))


def random_centres(count: int, input_count: int, seed: int, spread: float = 1.0) -> FloatArray:
    """``count`` centres drawn uniformly in ``[-spread, spread]^input_count`` (seeded)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-spread, spread, size=(count, input_count))


@dataclass(frozen=True, slots=True)
class AdaptationGains:
    """Learning rate ``Gamma`` (xi in Eq. 32), leakage ``sigma`` [1/s], weight bound, dead zone."""

    learning_rate: float
    leakage: float = 0.0
    max_weight_norm: float = float("inf")
    dead_zone: float = 0.0


class RBFNetwork:
    """One network with ``outputs`` outputs sharing its hidden layer (the arm's, Eq. 46)."""

    def __init__(
        self,
        centres: FloatArray,
        width: float,
        outputs: int,
        gains: AdaptationGains,
        input_offset: FloatArray | None = None,
        input_scale: FloatArray | None = None,
        bias_unit: bool = False,
    ) -> None:
        c = np.asarray(centres, dtype=float)
        count, inputs = c.shape
        self._centres = [[float(v) for v in row] for row in c]
        self._k = 1.0 / (width * width)
        self._offset = [0.0] * inputs if input_offset is None else [float(v) for v in input_offset]
        self._inv_scale = [1.0] * inputs if input_scale is None else [1.0 / float(v) for v in input_scale]
        self.bias_unit = bias_unit
        self.gains = gains
        self._outputs = outputs
        self._w = [[0.0] * outputs for _ in range(count + (1 if bias_unit else 0))]
        self._centre_tuples = tuple(tuple(row) for row in self._centres)

    @property
    def input_count(self) -> int:
        return len(self._offset)

    @property
    def weights(self) -> FloatArray:
        """Weights, one row per neuron (a copy, for logs and plots)."""
        return np.array(self._w)

    @property
    def weight_rows(self) -> Sequence[Sequence[float]]:
        """The live weights, one row per neuron (read only; :attr:`weights` is a copy)."""
        return self._w

    def set_weights(self, weights: FloatArray | Sequence[Sequence[float]]) -> None:
        """Replace the weights (same shape as :attr:`weights`)."""
        rows = np.asarray(weights, dtype=float)
        if rows.shape != (len(self._w), len(self._w[0])):
            raise ValueError(f"weights of shape {rows.shape}, expected {(len(self._w), len(self._w[0]))}")
        self._w = rows.tolist()

    def activations(self, x: Sequence[float]) -> list[float]:
        """Hidden layer ``h(X)`` of Eq. 25 for one input vector (normalised first)."""
        xn = [(xi - o) * sc for xi, o, sc in zip(x, self._offset, self._inv_scale, strict=True)]
        exp = math.exp
        k = self._k
        if len(xn) == 3:  # the arm's posture network, at 1 kHz
            x0, x1, x2 = xn
            h = [exp(-((x0 - c0) ** 2 + (x1 - c1) ** 2 + (x2 - c2) ** 2) * k) for c0, c1, c2 in self._centres]
        else:
            h = []
            for c in self._centres:
                d2 = 0.0
                for xj, cj in zip(xn, c, strict=True):
                    d = xj - cj
                    d2 += d * d
                h.append(exp(-d2 * k))
        if self.bias_unit:
            h.append(1.0)
        return h

    def output(self, h: Sequence[float]) -> list[float]:
        """``W_hat^T h`` (Eq. 46)."""
        if self._outputs == 3:
            o0 = o1 = o2 = 0.0
            for hj, (w0, w1, w2) in zip(h, self._w, strict=True):
                o0 += hj * w0
                o1 += hj * w1
                o2 += hj * w2
            return [o0, o1, o2]
        out = [0.0] * self._outputs
        for hj, wj in zip(h, self._w, strict=True):
            for i in range(len(out)):
                out[i] += hj * wj[i]
        return out

    def adapt(self, h: Sequence[float], s: Sequence[float], dt: float) -> None:
        """One explicit-Euler step of the update law (Eq. 54 read for W_hat)."""
        g = self.gains
        rate = dt * g.learning_rate
        keep = 1.0 - rate * g.leakage
        active = max(abs(v) for v in s) > g.dead_zone
        if not active and g.leakage == 0.0:
            return
        step = [rate * float(v) for v in s] if active else [0.0] * len(s)
        norm_sq = 0.0
        for hj, wj in zip(h, self._w, strict=True):
            for i in range(len(wj)):
                w = keep * wj[i] - step[i] * hj
                wj[i] = w
                norm_sq += w * w
        bound = g.max_weight_norm
        if norm_sq > bound * bound:
            f = bound / math.sqrt(norm_sq)
            for wj in self._w:
                for i in range(len(wj)):
                    wj[i] *= f

    def output_and_adapt(
        self, x: Sequence[float], s: Sequence[float], dt: float, learn: bool = True,
    ) -> list[float]:
        """``W_hat^T h(X)`` (Eqs. 25, 46) with the weights as they were, then (``learn``) Eq. 54.

        The same numbers, bit for bit, as ``h = activations(x); out = output(h)`` followed
        by ``adapt(h, s, dt)``, but in one pass over the neurons and without the lists in
        between: the arm's residual network (3 inputs, 3 outputs) runs at 1 kHz. Other
        shapes take the three calls.
        """
        if len(self._offset) != 3 or len(x) != 3 or self._outputs != 3 or len(s) != 3:
            h = self.activations(x)
            out = self.output(h)
            if learn:
                self.adapt(h, s, dt)
            return out
        g = self.gains
        rate = dt * g.learning_rate
        keep = 1.0 - rate * g.leakage
        s0, s1, s2 = s
        # the Euler step of Eq. 54 read for W_hat: w <- keep w - rate s h (none in the dead
        # zone unless there is leakage)
        update = False
        step0 = step1 = step2 = 0.0
        if learn:
            active = max(abs(s0), abs(s1), abs(s2)) > g.dead_zone
            update = active or g.leakage != 0.0
            if active:
                step0, step1, step2 = rate * float(s0), rate * float(s1), rate * float(s2)
        off0, off1, off2 = self._offset
        sc0, sc1, sc2 = self._inv_scale
        x0, x1, x2 = (x[0] - off0) * sc0, (x[1] - off1) * sc1, (x[2] - off2) * sc2
        k = self._k
        exp = math.exp
        rows = self._w
        o0 = o1 = o2 = 0.0
        norm_sq = 0.0
        j = 0
        for c0, c1, c2 in self._centre_tuples:
            hj = exp(-((x0 - c0) ** 2 + (x1 - c1) ** 2 + (x2 - c2) ** 2) * k)  # Eq. 25
            wj = rows[j]
            w0, w1, w2 = wj
            o0 += hj * w0
            o1 += hj * w1
            o2 += hj * w2
            if update:
                w0 = keep * w0 - step0 * hj
                w1 = keep * w1 - step1 * hj
                w2 = keep * w2 - step2 * hj
                wj[0], wj[1], wj[2] = w0, w1, w2
                norm_sq = norm_sq + w0 * w0 + w1 * w1 + w2 * w2
            j += 1
        if self.bias_unit:  # h = 1
            wj = rows[j]
            w0, w1, w2 = wj
            o0 += w0
            o1 += w1
            o2 += w2
            if update:
                w0 = keep * w0 - step0
                w1 = keep * w1 - step1
                w2 = keep * w2 - step2
                wj[0], wj[1], wj[2] = w0, w1, w2
                norm_sq = norm_sq + w0 * w0 + w1 * w1 + w2 * w2
        if update:
            bound = g.max_weight_norm
            if norm_sq > bound * bound:  # projection onto ||W_hat||_F <= bound
                f = bound / math.sqrt(norm_sq)
                for wj in rows:
                    wj[0] *= f
                    wj[1] *= f
                    wj[2] *= f
        return [o0, o1, o2]


class RBFBank:
    """``channels`` independent scalar networks with one layout (the platform's, Eq. 26).

    Each channel has its own inputs ``X_k`` (Table 1: ``(e, e_dot, x_d, x_d_dot, x_d_ddot)``)
    and weights. The centres must be Table 1's diagonal layout ``c_j = v_j [1 ... 1]``,
    which gives ``||X - c_j||^2 = ||X||^2 - 2 v_j sum(X) + n v_j^2``: a few float
    operations per neuron instead of a distance per input, so the six platform networks
    fit the 500 Hz loop on a Raspberry Pi. Plain floats throughout, for the same reason.
    """

    def __init__(
        self,
        channels: int,
        centres: FloatArray,
        width: float,
        gains: AdaptationGains,
        input_scale: FloatArray | None = None,
        bias_unit: bool = False,
    ) -> None:
        c = np.asarray(centres, dtype=float)
        if not np.allclose(c, c[:, :1]):
            raise ValueError("RBFBank needs diagonal centres c_j = v_j * [1, ..., 1] (Table 1 layout)")
        count, inputs = c.shape
        self.channels = channels
        values = [float(v) for v in c[:, 0]]
        # exponent of neuron j: -(s2 - 2 v_j s1 + n v_j^2) / b^2
        self._pairs = [(2.0 * v, inputs * v * v) for v in values]
        self._inv_width_sq = 1.0 / (width * width)
        scale = (
            np.ones(inputs) if input_scale is None
            else np.broadcast_to(np.asarray(input_scale, float), (inputs,))
        )
        self._inv_scale = [1.0 / float(v) for v in scale]
        self.bias_unit = bias_unit
        self.gains = gains
        self._w = [[0.0] * (count + (1 if bias_unit else 0)) for _ in range(channels)]

    @property
    def weights(self) -> FloatArray:
        """Weights, one row per channel (a copy, for logs and plots)."""
        return np.array(self._w)

    def activations(self, x: Sequence[Sequence[float]]) -> list[list[float]]:
        """``h(X_k)`` (Eq. 25) for every channel; ``x`` is one input row per channel."""
        inv_scale = self._inv_scale
        pairs = self._pairs
        k = self._inv_width_sq
        exp = math.exp
        bias = self.bias_unit
        out = []
        for row in x:
            s1 = s2 = 0.0
            for j in range(len(row)):
                v = row[j] * inv_scale[j]
                s1 += v
                s2 += v * v
            h = [exp((two_v * s1 - s2 - off) * k) for two_v, off in pairs]
            if bias:
                h.append(1.0)
            out.append(h)
        return out

    def output(self, h: Sequence[Sequence[float]]) -> list[float]:
        """``W_hat_k^T h_k`` per channel."""
        out = []
        for wk, hk in zip(self._w, h, strict=True):
            acc = 0.0
            for j in range(len(wk)):
                acc += wk[j] * hk[j]
            out.append(acc)
        return out

    def adapt(self, h: Sequence[Sequence[float]], s: Sequence[float], dt: float) -> None:
        """Update law of Eq. 32 (read for W_hat) per channel; ``s`` already input-weighted."""
        g = self.gains
        rate = dt * g.learning_rate
        keep = 1.0 - rate * g.leakage
        bound = g.max_weight_norm
        dead = g.dead_zone
        for wk, hk, sk in zip(self._w, h, s, strict=True):
            step = rate * sk if (sk > dead or sk < -dead) else 0.0
            norm_sq = 0.0
            for j in range(len(wk)):
                w = keep * wk[j] - step * hk[j]
                wk[j] = w
                norm_sq += w * w
            if norm_sq > bound * bound:
                f = bound / math.sqrt(norm_sq)
                for j in range(len(wk)):
                    wk[j] *= f

    def output_and_adapt(self, x: Sequence[Sequence[float]], s: Sequence[float], dt: float) -> list[float]:
        """``W_hat_k^T h(X_k)`` per channel with the weights as they were, then Eq. 32.

        The same numbers, bit for bit, as ``h = activations(x); out = output(h)`` followed
        by ``adapt(h, s, dt)``, in one pass per channel and without the lists in between.
        """
        g = self.gains
        rate = dt * g.learning_rate
        keep = 1.0 - rate * g.leakage
        bound_sq = g.max_weight_norm * g.max_weight_norm
        dead = g.dead_zone
        inv_scale = self._inv_scale
        pairs = self._pairs
        k = self._inv_width_sq
        exp = math.exp
        bias = self.bias_unit
        out = []
        for wk, row, sk in zip(self._w, x, s, strict=True):
            s1 = s2 = 0.0
            for xj, sc in zip(row, inv_scale, strict=True):
                v = xj * sc
                s1 += v
                s2 += v * v
            step = rate * sk if (sk > dead or sk < -dead) else 0.0
            acc = 0.0
            norm_sq = 0.0
            j = 0
            for two_v, off in pairs:
                hj = exp((two_v * s1 - s2 - off) * k)  # Eq. 25 for the diagonal centres
                wj = wk[j]
                acc += wj * hj
                w = keep * wj - step * hj  # Eq. 32 read for W_hat
                wk[j] = w
                norm_sq += w * w
                j += 1
            if bias:  # h = 1
                wj = wk[j]
                acc += wj
                w = keep * wj - step
                wk[j] = w
                norm_sq += w * w
            out.append(acc)
            if norm_sq > bound_sq:
                f = g.max_weight_norm / math.sqrt(norm_sq)
                for j in range(len(wk)):
                    wk[j] *= f
        return out
