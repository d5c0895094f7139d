"""The LSTM recurrence of ``2K`` stacked nets over a minibatch, with sequence starts, as one autograd node.

PyTorch's LSTM cell (``aten/src/ATen/native/RNN.cpp``, ``LSTMCell``): gates ``(b_hh + W_hh h) + (b_ih + W_ih x)``
cut into ``(i, f, g, o)``, ``c' = σ(f) c + σ(i) tanh(g)``, ``h' = σ(o) tanh(c')``.  At a step that starts a
sequence the state is replaced by a constant (the state stored in the rollout, times ``1 - episode_start``),
so no gradient flows across it.  The backward pass through time is written out: the recurrent weight's gradient
is one batched product over the minibatch's steps instead of one per step.  :class:`LSTMRecurrence` is in torch
ops (any device); :class:`LSTMRecurrenceNumpy` computes the same in numpy, the CPU default.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from cfb_sb3.batched.policy import tanh

__all__ = ["LSTMRecurrence", "LSTMRecurrenceNumpy", "sigmoid_into"]


class LSTMRecurrence(th.autograd.Function):
    """The LSTM recurrence over ``T`` steps of ``2K`` nets, with sequence starts; backward through time by hand.

    Inputs: ``xproj`` ``(2K, T, 4H)`` (``b_ih + x W_ih^T``, the input's share of the gates, differentiable),
    ``w_hh`` ``(2K, 4H, H)`` and ``b_hh`` ``(2K, 1, 4H)`` (differentiable), and the constants ``init_h`` /
    ``init_c`` ``(2K, T, H)`` (the state a sequence starting at step ``t`` starts from, already multiplied by
    ``1 - episode_start``), ``start`` ``(2K, T)`` bool (step ``t`` starts a sequence; step 0 always does) and
    ``start_any`` (a Python list: whether any net starts a sequence at ``t``).  Output: ``h_t`` ``(2K, T, H)``.
    """

    @staticmethod
    def forward(
        ctx: Any,
        xproj: th.Tensor,
        w_hh: th.Tensor,
        b_hh: th.Tensor,
        init_h: th.Tensor,
        init_c: th.Tensor,
        start: th.Tensor,
        start_any: list[bool],
    ) -> th.Tensor:
        n, steps, four_h = xproj.shape
        hidden = four_h // 4
        w_t = w_hh.transpose(1, 2)
        h_in = xproj.new_empty(n, steps, hidden)
        c_in = xproj.new_empty(n, steps, hidden)
        acts = xproj.new_empty(n, steps, four_h)  # σ(i), σ(f), tanh(g), σ(o)
        tanh_c = xproj.new_empty(n, steps, hidden)
        out = xproj.new_empty(n, steps, hidden)
        h = init_h[:, :1]
        c = init_c[:, :1]
        for t in range(steps):
            if t and start_any[t]:
                m = start[:, t].view(n, 1, 1)
                h = th.where(m, init_h[:, t : t + 1], h)
                c = th.where(m, init_c[:, t : t + 1], c)
            h_in[:, t : t + 1] = h
            c_in[:, t : t + 1] = c
            gates = th.baddbmm(b_hh, h, w_t).add_(xproj[:, t : t + 1])
            a = acts[:, t : t + 1]
            th.sigmoid(gates[..., : 2 * hidden], out=a[..., : 2 * hidden])
            a[..., 2 * hidden : 3 * hidden] = tanh(gates[..., 2 * hidden : 3 * hidden])
            th.sigmoid(gates[..., 3 * hidden :], out=a[..., 3 * hidden :])
            i, f, g, o = a[..., :hidden], a[..., hidden : 2 * hidden], a[..., 2 * hidden : 3 * hidden], a[..., 3 * hidden :]
            c = (f * c).add_(i * g)
            tc = tanh(c)
            h = o * tc
            tanh_c[:, t : t + 1] = tc
            out[:, t : t + 1] = h
        ctx.save_for_backward(w_hh, h_in, c_in, acts, tanh_c, start)
        ctx.start_any = start_any
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: th.Tensor) -> tuple[th.Tensor | None, ...]:
        w_hh, h_in, c_in, acts, tanh_c, start = ctx.saved_tensors
        n, steps, hidden = h_in.shape
        d_gates = grad_out.new_empty(n, steps, 4 * hidden)
        dh = grad_out.new_zeros(n, 1, hidden)
        dc = grad_out.new_zeros(n, 1, hidden)
        for t in reversed(range(steps)):
            a = acts[:, t : t + 1]
            i, f, g, o = a[..., :hidden], a[..., hidden : 2 * hidden], a[..., 2 * hidden : 3 * hidden], a[..., 3 * hidden :]
            tc = tanh_c[:, t : t + 1]
            dh = dh + grad_out[:, t : t + 1]
            dc = dc + dh * o * (1 - tc * tc)
            dg = d_gates[:, t : t + 1]
            dg[..., :hidden] = dc * g * (i * (1 - i))
            dg[..., hidden : 2 * hidden] = dc * c_in[:, t : t + 1] * (f * (1 - f))
            dg[..., 2 * hidden : 3 * hidden] = dc * i * (1 - g * g)
            dg[..., 3 * hidden :] = dh * tc * (o * (1 - o))
            if t == 0:
                break
            dh = th.bmm(dg, w_hh)
            dc = dc * f
            if ctx.start_any[t]:  # a sequence starts at t: its state is a constant of the rollout
                keep = (~start[:, t]).view(n, 1, 1).to(dh.dtype)
                dh = dh * keep
                dc = dc * keep
        d_w_hh = th.bmm(d_gates.transpose(1, 2), h_in)
        d_b_hh = d_gates.sum(1, keepdim=True)
        return d_gates, d_w_hh, d_b_hh, None, None, None, None


def sigmoid_into(x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(-x))`` into ``out`` (torch's CPU sigmoid computes the same expression)."""
    np.negative(x, out=out)
    np.exp(out, out=out)
    out += 1.0
    return np.reciprocal(out, out=out)


class LSTMRecurrenceNumpy(th.autograd.Function):
    """:class:`LSTMRecurrence` computed in numpy (CPU float32), with the per-step work cut to the recurrence.

    On these small arrays a numpy ufunc or stacked ``matmul`` costs less than a torch op (docs/costs.md).  What
    does not depend on the previous step is done for all steps at once: ``b_hh`` is added to the input's share of
    the gates before the loop, the stored input states are read off the outputs after it, and the backward pass's
    gate derivatives are products over all steps; the loop keeps ~13 operations per step forward and ~7 backward.
    The sums are associated differently from torch's, so the two agree to float32 rounding (tested).
    """

    @staticmethod
    def forward(
        ctx: Any,
        xproj: th.Tensor,
        w_hh: th.Tensor,
        b_hh: th.Tensor,
        init_h: th.Tensor,
        init_c: th.Tensor,
        start: th.Tensor,
        start_any: list[bool],
    ) -> th.Tensor:
        w = w_hh.detach().numpy()
        w_t = w.transpose(0, 2, 1)
        xb = xproj.detach().numpy() + b_hh.detach().numpy()
        ih, ic, st = init_h.numpy(), init_c.numpy(), start.numpy()
        n, steps, four_h = xb.shape
        hid = four_h // 4
        acts = np.empty((n, steps, four_h), dtype=np.float32)  # σ(i), σ(f), tanh(g), σ(o)
        c_out = np.empty((n, steps, hid), dtype=np.float32)
        tanh_c = np.empty((n, steps, hid), dtype=np.float32)
        out = np.empty((n, steps, hid), dtype=np.float32)
        gates = np.empty((n, 1, four_h), dtype=np.float32)
        tmp = np.empty((n, 1, hid), dtype=np.float32)
        h, c = ih[:, :1], ic[:, :1]
        for t in range(steps):
            if t and start_any[t]:
                m = st[:, t].reshape(n, 1, 1)
                h = np.where(m, ih[:, t : t + 1], h)
                c = np.where(m, ic[:, t : t + 1], c)
            np.matmul(h, w_t, out=gates)
            gates += xb[:, t : t + 1]
            a = acts[:, t : t + 1]
            sigmoid_into(gates, a)
            np.tanh(gates[..., 2 * hid : 3 * hid], out=a[..., 2 * hid : 3 * hid])
            ct = c_out[:, t : t + 1]
            np.multiply(a[..., hid : 2 * hid], c, out=ct)
            np.multiply(a[..., :hid], a[..., 2 * hid : 3 * hid], out=tmp)
            ct += tmp
            tc = tanh_c[:, t : t + 1]
            np.tanh(ct, out=tc)
            h = np.multiply(a[..., 3 * hid :], tc, out=out[:, t : t + 1])
            c = ct
        ctx.save_for_backward(w_hh)
        ctx.arrays = (out, c_out, acts, tanh_c, ih, ic, st)
        ctx.start_any = start_any
        return th.from_numpy(out)

    @staticmethod
    def backward(ctx: Any, grad_out: th.Tensor) -> tuple[th.Tensor | None, ...]:
        (w_hh,) = ctx.saved_tensors
        w = w_hh.detach().numpy()
        out, c_out, acts, tanh_c, ih, ic, st = ctx.arrays
        go = grad_out.contiguous().numpy()
        n, steps, hid = out.shape
        # the states each step started from: the previous step's, or the stored one where a sequence starts
        h_in = np.empty_like(out)
        c_in = np.empty_like(c_out)
        h_in[:, 1:], c_in[:, 1:] = out[:, :-1], c_out[:, :-1]
        np.copyto(h_in, ih, where=st[..., None])
        np.copyto(c_in, ic, where=st[..., None])
        i, f, g, o = (acts[..., j * hid : (j + 1) * hid] for j in range(4))
        fac = np.empty((n, steps, 3, hid), dtype=np.float32)  # d gate / d c for the i, f, g gates
        np.multiply(g, i * (1 - i), out=fac[:, :, 0])
        np.multiply(c_in, f * (1 - f), out=fac[:, :, 1])
        np.multiply(i, 1 - g * g, out=fac[:, :, 2])
        o_dtc = o * (1 - tanh_c * tanh_c)  # d c / d h through h = o tanh(c)
        tc_do = tanh_c * (o * (1 - o))  # d o-gate / d h
        d_gates4 = np.empty((n, steps, 4, hid), dtype=np.float32)
        d_gates = d_gates4.reshape(n, steps, 4 * hid)
        dh = np.zeros((n, 1, hid), dtype=np.float32)
        dc = np.zeros((n, 1, hid), dtype=np.float32)
        tmp = np.empty((n, 1, hid), dtype=np.float32)
        for t in reversed(range(steps)):
            dh = dh + go[:, t : t + 1]
            np.multiply(dh, o_dtc[:, t : t + 1], out=tmp)
            dc += tmp
            np.multiply(dc[:, :, None, :], fac[:, t : t + 1], out=d_gates4[:, t : t + 1, :3])
            np.multiply(dh, tc_do[:, t : t + 1], out=d_gates4[:, t : t + 1, 3])
            if t == 0:
                break
            dh = np.matmul(d_gates[:, t : t + 1], w)
            dc = dc * f[:, t : t + 1]
            if ctx.start_any[t]:  # a sequence starts at t: its state is a constant of the rollout
                keep = (~st[:, t]).reshape(n, 1, 1).astype(np.float32)
                dh *= keep
                dc *= keep
        d_w_hh = np.matmul(d_gates.transpose(0, 2, 1), h_in)
        d_b_hh = d_gates.sum(1, keepdims=True)
        return th.from_numpy(d_gates), th.from_numpy(d_w_hh), th.from_numpy(d_b_hh), None, None, None, None
