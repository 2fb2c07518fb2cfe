"""The first-order linear recursion y_k = a y_{k-1} + b x_k, vectorised over samples. No printing.

What the observers (eqs. 46, 67: r = K_O / (s + K_O) ..., discretized exactly) and the causal
low-passes of the motion phases share; here, below both, so that neither needs scipy (whose
signal package takes ~0.5 s to import).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from collide.errors import MonitorError

FloatArray = npt.NDArray[np.float64]

FILTER_SEGMENT = 1 << 16  # samples per pass of first_order_filter (whole blocks)


def first_order_filter(x: FloatArray, a: float, b: float | None = None, *, out: FloatArray | None = None) -> FloatArray:
    """y_k = a y_{k-1} + b x_k (b = 1 - a by default), y_{-1} = 0, along axis 0 of (N, m) x.

    Vectorised without a per-sample loop: in blocks of L samples, short enough that
    a^-L stays below e^30, y = a^k * cumsum(a^-j b x_j); the block end states are then
    carried forward (a loop over N / L blocks). Equal to scipy.signal.lfilter([b], [1, -a], x)
    to round-off. out: a float64 buffer of x's shape (x itself allowed) to run in, bit for bit
    the same result (for callers that filter many short inputs).

    Raises:
        MonitorError: a outside [0, 1), or an out of another shape or type than x's.
    """
    if not 0.0 <= a < 1.0:
        raise MonitorError(f"first-order filter pole must be in [0, 1), got {a}")
    gain = 1.0 - a if b is None else b
    x = np.asarray(x, dtype=np.float64)
    if out is None:
        return _filter_into(x, a, gain, np.empty(x.shape))
    if out.shape != x.shape or out.dtype != np.float64:
        raise MonitorError(
            f"first-order filter buffer {out.shape} {out.dtype} must be float64 of the input's {x.shape}"
        )
    if not out.flags.c_contiguous:  # the blocks are reshaped views of the buffer
        np.copyto(out, _filter_into(x, a, gain, np.empty(x.shape)))
        return out
    return _filter_into(x, a, gain, out)


def _filter_into(x: FloatArray, a: float, gain: float, out: FloatArray) -> FloatArray:
    """first_order_filter(x, a, gain) computed in the C-contiguous buffer out (x itself allowed).

    Blocks of L samples from the first (a last partial block is a zero-padded one's first
    samples: a cumulative sum's prefix does not see the padding), whole blocks in segments of
    about FILTER_SEGMENT samples so that the carry's temporary stays small on long inputs.
    """
    if out is not x:
        np.copyto(out, x)
    n = x.shape[0]
    if a == 0.0 or n == 0:
        out *= gain
        return out
    block = int(max(1, min(n, 30.0 // -np.log(a))))
    tail = x.shape[1:]
    powers = a ** np.arange(block, dtype=np.float64)  # a^j within a block
    # a^j on every column: (L, ...) operands as long as a block, so that numpy's inner loop runs
    # over the whole block (against (L, 1) it would be a row of the few columns long)
    pw = np.broadcast_to(powers.reshape((block,) + (1,) * len(tail)), (block, *tail)).copy()
    step = a * powers  # a^(j+1): how block k's start state reaches its sample j
    carry = np.zeros(tail)
    whole = n - n % block
    segment = block * max(1, FILTER_SEGMENT // block)
    for lo in range(0, whole, segment):
        hi = min(whole, lo + segment)
        carry = _blocks(out[lo:hi].reshape((-1, block, *tail)), pw, step, gain, carry)
    if whole < n:
        width = n - whole
        _blocks(out[whole:].reshape((1, width, *tail)), pw[:width], step[:width], gain, carry)
    return out


def _blocks(part: FloatArray, pw: FloatArray, step: FloatArray, gain: float, carry: FloatArray) -> FloatArray:
    """Filter the (K, L, ...) blocks of part in place from the state carry; returns the last block's end state.

    Each block from zero: a^j * cumsum(a^-j x_j) * gain. Then block k's start state c_k: c_0 =
    carry, c_(k+1) = y_end(k) + a^L c_k (its end from zero plus the start state's share, a loop
    over the K blocks on one row each), and block k gets a^(j+1) c_k: the same products and sums
    as adding them block after block.
    """
    part /= pw
    np.cumsum(part, axis=1, out=part)
    part *= pw
    part *= gain
    shape = (step.shape[0],) + (1,) * (part.ndim - 2)
    if part.shape[0] == 1:  # one block (a short input, or the last partial one)
        part[0] += step.reshape(shape) * carry
        end: FloatArray = part[0, -1].copy()
        return end
    ends = part[:, -1]  # each block's end from zero (read before the starts are added)
    starts = np.empty_like(ends)
    last = step[-1]
    for k in range(part.shape[0]):
        starts[k] = carry
        carry = ends[k] + last * carry
    part += np.einsum("j,k...->kj...", step, starts)  # a^(j+1) c_k, the outer product
    return carry
