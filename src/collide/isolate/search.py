"""The surface search of isolate.contact: pure-force contact points when J_i lacks row rank (IV-B).

For every point x of the link's surface grid (outward normal n) and every sample: the contact
Jacobian J_c(x) = J_v - S(x - o_i) J_omega (eq. 60), the force f(x) = (J_c^T)# mu (eq. 65), i.e.
the solution of G f = J_c mu with G = J_c J_c^T (+ 1e-12 I), and the residual
rho(x) = |mu - J_c^T f|; only points where f pushes into the surface (f . n < 0) count. With k
non-zero columns of J_i there are k equations for 5 unknowns (2 on the surface, 3 of f): k = 5
leaves isolated solutions, k = 4 a curve of them (ambiguous). Points with
rho <= rho_min + delta are "consistent", delta = max(2 mu_noise sqrt(k - 3), 0.02 |mu|).

Layout. The grid has thousands of points and J_c is 3 x k: the points run along the last axis
(one (b, P) array per entry of r, J_c, G and f), so that each numpy operation covers a chunk's
points at once instead of looping over 3 x k matrices (and their LAPACK calls, one per
point). G, symmetric positive definite with its 1e-12 I, is solved by its Cholesky factor in
closed form. Only the columns of the joints that move link i enter J_c (the others are 0);
in rho the residual of the others is mu itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SEARCH_BUDGET = 100_000  # samples x surface points per vectorised chunk
SPREAD_POINTS = 5
_REGULARISATION = 1e-12  # added to G's diagonal: a point where J_c loses rank still solves


@dataclass(frozen=True, eq=False)
class SearchResult:
    searched: npt.NDArray[np.bool_]  # (B,)
    best: FloatArray  # (B, 3) world
    force: FloatArray  # (B, 3)
    residual: FloatArray  # (B,)
    ambiguity: FloatArray  # (B,)
    force_range: FloatArray  # (B, 2)
    points: FloatArray  # (B, K, 3)
    confidence: FloatArray  # (B,)

    @staticmethod
    def empty(B: int, k: int = SPREAD_POINTS) -> SearchResult:
        return SearchResult(
            searched=np.zeros(B, dtype=bool),
            best=np.full((B, 3), np.nan),
            force=np.full((B, 3), np.nan),
            residual=np.full(B, np.nan),
            ambiguity=np.full(B, np.nan),
            force_range=np.full((B, 2), np.nan),
            points=np.full((B, k, 3), np.nan),
            confidence=np.zeros(B),
        )


def surface_search(
    grid: tuple[FloatArray, FloatArray],
    J: FloatArray,
    origin: FloatArray,
    joint_pose: FloatArray,
    mu: FloatArray,
    idx: IntArray,
    n_cols: int,
    mu_noise_nm: float,
    miss_scale_m: float,
) -> SearchResult:
    """The pure-force contact points on the surface that explain mu, for the samples idx (module docstring).

    grid: (P, 3) points and (P, 3) outward normals in the joint's frame; J (B, 6, n) J_i
    (LOCAL_WORLD_ALIGNED), origin (B, 3) o_i, joint_pose (B, 4, 4), mu (B, n); n_cols: the
    non-zero columns of J_i. The confidence as isolate.contact._confidence's: the force noise
    can fake against |f|, the fit, the ambiguity (scale miss_scale_m).
    """
    out = SearchResult.empty(J.shape[0])
    pts, nrm = grid
    P = pts.shape[0]
    dof = max(n_cols - 3, 1)
    moving = np.flatnonzero(np.any(J[idx] != 0.0, axis=(0, 1)))  # J_c's other columns are 0
    still = np.setdiff1d(np.arange(J.shape[2]), moving)
    chunk = max(1, SEARCH_BUDGET // P)
    for c in range(0, idx.size, chunk):
        sel = idx[c : c + chunk]
        b = sel.size
        R, t = joint_pose[sel, :3, :3], joint_pose[sel, :3, 3]
        xw = np.einsum("bij,jp->ibp", R, pts.T) + t.T[:, :, None]  # (3, b, P) world points
        nw = np.einsum("bij,jp->ibp", R, nrm.T)  # (3, b, P) world normals
        r = xw - origin[sel].T[:, :, None]  # x - o_i
        Jv = J[sel][:, :3, moving].transpose(1, 2, 0)[..., None]  # (3, k, b, 1)
        Jw = J[sel][:, 3:, moving].transpose(1, 2, 0)[..., None]
        # eq. 60: J_c = J_v - r x J_omega, column by column: contact.contact_jacobian's rows (the same
        # operations, so the same bits), laid out component first over the grid points
        jc = np.empty((3, moving.size, b, P))
        for i in range(3):
            u, v = (i + 1) % 3, (i + 2) % 3
            np.subtract(Jv[i], r[u] * Jw[v] - r[v] * Jw[u], out=jc[i])
        mu_m = mu[sel][:, moving].T  # (k, b)
        rhs = np.einsum("ikbp,kb->ibp", jc, mu_m)  # J_c mu
        gram = {(i, j): np.einsum("kbp,kbp->bp", jc[i], jc[j]) for i in range(3) for j in range(i, 3)}
        f = _solve_spd(gram, rhs)  # (3, b, P)
        miss = mu_m[:, :, None] - np.einsum("ikbp,ibp->kbp", jc, f)  # mu - J_c^T f, moving joints
        still_sq = np.einsum("bk,bk->b", mu[sel][:, still], mu[sel][:, still])[:, None]
        res = np.sqrt(np.einsum("kbp,kbp->bp", miss, miss) + still_sq)  # rho
        push = np.einsum("ibp,ibp->bp", f, nw) < 0
        score = np.where(push, res, np.inf)
        best = np.argmin(score, axis=1)
        rows = np.arange(b)
        rho_min = score[rows, best]
        valid = np.isfinite(rho_min)
        delta = np.maximum(2.0 * mu_noise_nm * np.sqrt(dof), 0.02 * np.linalg.norm(mu[sel], axis=1))
        consistent = score <= (rho_min + delta)[:, None]
        xb = xw[:, rows, best]  # (3, b)
        dist = np.sqrt(np.einsum("ibp,ibp->bp", xw - xb[:, :, None], xw - xb[:, :, None]))
        spread = np.max(np.where(consistent, dist, 0.0), axis=1)
        fn = np.sqrt(np.einsum("ibp,ibp->bp", f, f))
        fmin = np.min(np.where(consistent, fn, np.inf), axis=1)
        fmax = np.max(np.where(consistent, fn, -np.inf), axis=1)
        for j, k in enumerate(sel):
            if valid[j]:
                out.points[k] = _farthest_points(xw[:, j, consistent[j]].T, xb[:, j], SPREAD_POINTS)
        fb = f[:, rows, best].T  # (b, 3)
        Jcb = np.zeros((b, 3, J.shape[2]))  # J_c at the best points, every column
        Jcb[..., moving] = jc[:, :, rows, best].transpose(2, 0, 1)
        pinv_norm = np.linalg.norm(np.linalg.pinv(np.swapaxes(Jcb, 1, 2)), ord=2, axis=(1, 2))
        fbn = np.linalg.norm(fb, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c_snr = np.clip(1.0 - mu_noise_nm * pinv_norm / fbn, 0.0, 1.0)
        c_fit = np.exp(-rho_min / (3.0 * mu_noise_nm * np.sqrt(dof) + 1e-12))
        c_amb = np.exp(-spread / miss_scale_m)
        out.searched[sel] = valid
        out.best[sel] = np.where(valid[:, None], xb.T, np.nan)
        out.force[sel] = np.where(valid[:, None], fb, np.nan)
        out.residual[sel] = np.where(valid, rho_min, np.nan)
        out.ambiguity[sel] = np.where(valid, spread, np.nan)
        out.force_range[sel] = np.where(valid[:, None], np.stack([fmin, fmax], axis=1), np.nan)
        out.confidence[sel] = np.where(valid, np.nan_to_num(c_snr * c_fit * c_amb), 0.0)
    return out


def _solve_spd(gram: dict[tuple[int, int], FloatArray], rhs: FloatArray) -> FloatArray:
    """f with (G + 1e-12 I) f = rhs for every point: G's upper entries gram[(i, j)] (b, P), rhs (3, b, P).

    The Cholesky factor L L^T of the 3 x 3 matrix in closed form, then the two triangular solves.
    """
    g = {key: val + _REGULARISATION if key[0] == key[1] else val for key, val in gram.items()}
    l00 = np.sqrt(g[0, 0])
    l10, l20 = g[0, 1] / l00, g[0, 2] / l00
    l11 = np.sqrt(g[1, 1] - l10 * l10)
    l21 = (g[1, 2] - l20 * l10) / l11
    l22 = np.sqrt(g[2, 2] - l20 * l20 - l21 * l21)
    y0 = rhs[0] / l00
    y1 = (rhs[1] - l10 * y0) / l11
    y2 = (rhs[2] - l20 * y0 - l21 * y1) / l22
    f = np.empty_like(rhs)
    f[2] = y2 / l22
    f[1] = (y1 - l21 * f[2]) / l11
    f[0] = (y0 - l10 * f[1] - l20 * f[2]) / l00
    return f


def _farthest_points(points: FloatArray, start: FloatArray, k: int) -> FloatArray:
    """Up to k points of (m, 3) spread over the set (farthest-point sampling from start)."""
    out = np.full((k, 3), np.nan)
    if points.shape[0] == 0:
        return out
    chosen = [start]
    d = np.linalg.norm(points - start, axis=1)
    for _ in range(k - 1):
        j = int(np.argmax(d))
        if d[j] < 1e-3:
            break
        chosen.append(points[j])
        d = np.minimum(d, np.linalg.norm(points - points[j], axis=1))
    out[: len(chosen)] = np.array(chosen)
    return out
