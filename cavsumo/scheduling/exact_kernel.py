"""numba kernel of the exact branch and bound (strategy "exact", kernel="compiled").

The tree, the arrival arithmetic, the lower bounds and the clipped-state dominance
are those of the pure-Python reference in `cavsumo.strategies.exact` (its module
docstring explains why they are exact); this module lays them out for numba and
tightens them:

- The free CAVs are numbered by lane position `p` (lane l holds `off[l]..off[l+1]-1`).
- Depth-first search on an explicit stack of frames (one per depth: the node's state,
  its children with their lower bounds, the next child to visit). It runs in chunks of
  nodes; the Python driver reads the clock between chunks (numba cannot cheaply) and
  sizes the next chunk from the measured node rate (about 2 ms of work). A chunk ends
  at a node boundary and the search resumes exactly where it stopped, so the order of
  the search never depends on the budget, only where it stops does.
- A child's bound is computed when its parent is expanded, and children are visited
  by increasing bound (ties: earliest arrival, then vehicle index): once one cannot
  beat the incumbent, neither can its later siblings. After a stop the unvisited
  children on the stack are exactly the unexplored nodes, so min(incumbent, their
  bounds) is a lower bound on the optimum.
- The single-resource bound is strengthened: a CAV's delay a − lb is the same on every
  resource it uses, so giving each remaining CAV to one resource (largest excess first)
  and summing the single-machine excess of each resource's share is also a bound.
- Dominance: an open-addressing hash table keyed by the mixed-radix code of the lane
  pointer vector, each key heading a linked list (in an entry pool) of its Pareto
  states (cost, clipped free times, clipped lane last arrivals). Clipping uses the
  root lane bound of each CAV (a lower bound on its arrival in every node) instead of
  σ̂. The driver doubles table and pool between chunks when they fill, up to a cap;
  past the cap the table is cleared, which only loses pruning, never exactness.
- Incumbent before the search: the reference sequence, the greedy one, `ROLLOUTS`
  randomised greedy sequences (xorshift noise from a fixed seed) and a best-reinsertion
  local search on the best of them (move one CAV elsewhere, keeping the lane order).
  A search still running after `BEAM_AFTER` nodes (a hard one) pauses for a beam
  search guided by the same lower bound, then resumes with its incumbent: a better
  incumbent prunes the rest of the tree, and stored states stay valid (their subtrees
  hold nothing better than the old incumbent, so nothing better than the new one). The
  pause comes at that exact node count, whatever the chunking, so it is deterministic.

Deterministic: the same input gives the same plan, node count and bound. With
`mirror=True` the kernel makes exactly the reference's choices (children by arrival,
the reference's bound and clipping, only the reference and greedy seeds), which the
tests use to check it node for node against the Python kernel.

Data travel as tuples of arrays: P (problem, `_pack`), S (search state, `_state`), W
(scratch, `_workspace`) and M (dominance table). The kernels called from Python
unpack them whole; the helpers they call take plain arrays.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

INF = math.inf
TOL = 1e-10  # the reference's COST_TOL: costs closer than this count as equal

DONE, MORE, GROW = 0, 1, 2  # what a chunk of the search ended with
# integer counters in `ist`
I_DEPTH, I_NODES, I_LEAVES, I_KEYS, I_ENTS, I_FREE, I_EVAL, I_FOUND = range(8)
CODE_LIMIT = 1 << 62  # the pointer code must fit in int64 for the dominance table
MAX_SLOTS = 1 << 22  # dominance table cap (slots; at most half are used)
MAX_ENTRIES = 1 << 21  # Pareto state pool cap
ROLLOUTS = 32  # randomised greedy seeds
BEAM_AFTER = 2000  # nodes after which an unfinished search runs the beam search once
BEAM_WORK = 4096  # children the beam evaluates (its width: this / (CAVs x lanes), 4..64)
WORK_CAP = 60_000  # local search: at most this many CAV placements (a fraction of a ms)
PASSES = 4  # local search passes over the sequence
SEED = 0x2545F4914F6CDD1D  # of the rollouts' xorshift noise
MASK63 = 0x7FFFFFFFFFFFFFFF


# ---------------------------------------------------------------- arithmetic shared with the reference


@numba.njit(cache=True)
def _arrive(p, free, last, e, nu, uz, uo, rear):
    """Earliest arrival of lane position p after `free` and its lane's last arrival `last`."""
    a = e[p]
    t = last + rear
    if t > a:
        a = t
    for u in range(nu[p]):
        t = free[uz[p, u]] - uo[p, u]
        if t > a:
            a = t
    return a


@numba.njit(cache=True)
def _occupy(p, a, free, nu, uz, uo, clr):
    """Resources of lane position p stay busy for its clearance after it passes them."""
    for u in range(nu[p]):
        z = uz[p, u]
        t = a + uo[p, u] + clr[p]
        if t > free[z]:
            free[z] = t


@numba.njit(cache=True)
def _excess(row, rowp, m, pz, taken, skip):
    """Least Σ (t_j − r_j) of the users in `row` (sorted release times r; with `skip`,
    those with taken[rowp[k]] are left out) on one machine with gap `pz`."""
    k0 = 0
    if skip:
        while k0 < m and taken[rowp[k0]]:
            k0 += 1
        if k0 == m:
            return 0.0
    t = row[k0] - pz
    x = 0.0
    for k in range(k0, m):
        if skip and taken[rowp[k]]:
            continue
        rk = row[k]
        t += pz
        if rk > t:
            t = rk
        else:
            x += t - rk
    return x


@numba.njit(cache=True)
def _bound(
    ptr,
    free,
    ll,
    g,
    cut,
    off,
    e,
    lat,
    cnt,
    ref,
    nu,
    uz,
    uo,
    rear,
    pmin,
    use_res,
    part,
    rel,
    relp,
    nrel,
    xs,
    taken,
    hint,
):
    """Lower bound on every completion of a node (lane bound plus single-resource
    excess), INF when some remaining CAV is late in every completion. Returns a weaker
    (still valid) bound as soon as it reaches `cut`."""
    L = ptr.shape[0]
    R = free.shape[0]
    h = g
    for z in range(R):
        nrel[z] = 0
    for l in range(L):
        k = off[l] + ptr[l]
        end = off[l + 1]
        prev = ll[l] + rear
        while k < end:
            a = e[k] if e[k] > prev else prev
            for u in range(nu[k]):
                t = free[uz[k, u]] - uo[k, u]
                if t > a:
                    a = t
            if a > lat[k]:
                return INF
            if cnt[k]:
                h += a - ref[k]
            if use_res:
                for u in range(nu[k]):
                    z = uz[k, u]
                    rel[z, nrel[z]] = a + uo[k, u]
                    relp[z, nrel[z]] = k
                    nrel[z] += 1
                taken[k] = False
            prev = a + rear
            k += 1
    if h >= cut or not use_res:
        return h
    extra = 0.0
    z0 = hint[0]
    for s in range(R):
        z = (z0 + s) % R  # the resource that settled the last bound first: often ends it early
        m = nrel[z]
        xs[z] = 0.0
        if m < 2:
            continue
        row = rel[z]
        rowp = relp[z]
        for i in range(1, m):  # insertion sort: the lanes' release times are nearly sorted
            v = row[i]
            vp = rowp[i]
            j = i - 1
            while j >= 0 and row[j] > v:
                row[j + 1] = row[j]
                rowp[j + 1] = rowp[j]
                j -= 1
            row[j + 1] = v
            rowp[j + 1] = vp
        x = _excess(row, rowp, m, pmin[z], taken, False)
        xs[z] = x
        if x > extra:
            extra = x
            if h + extra >= cut:
                hint[0] = z
                return h + extra
    if not part:
        return h + extra
    # a CAV's delay a − lb is the same on all its resources: share the CAVs out over
    # the resources (largest excess first) and add up each share's excess
    total = 0.0
    for _ in range(R):
        zb = -1
        for z in range(R):
            if xs[z] > 0.0 and (zb < 0 or xs[z] > xs[zb]):
                zb = z
        if zb < 0:
            break
        xs[zb] = 0.0
        total += _excess(rel[zb], relp[zb], nrel[zb], pmin[zb], taken, True)
        for k in range(nrel[zb]):
            taken[relp[zb, k]] = True
    if total > extra:
        extra = total
    return h + extra


@numba.njit(cache=True)
def _walk(seq, free0, ll0, g0, lane_of, e, lat, cnt, ref, nu, uz, uo, clr, rear, free, ll):
    """Cost and feasibility of a complete free part (lane positions), same arithmetic as the search."""
    free[:] = free0
    ll[:] = ll0
    g = g0
    ok = True
    for q in range(seq.shape[0]):
        p = seq[q]
        l = lane_of[p]
        a = _arrive(p, free, ll[l], e, nu, uz, uo, rear)
        if a > lat[p]:
            ok = False
        _occupy(p, a, free, nu, uz, uo, clr)
        if a > ll[l]:
            ll[l] = a
        if cnt[p]:
            g += a - ref[p]
    return g, ok


# ---------------------------------------------------------------- incumbent


@numba.njit(cache=True)
def _xorshift(s):
    """Next state of a 63-bit xorshift generator (never 0 from a non-zero state)."""
    s ^= (s << 13) & MASK63
    s ^= s >> 7
    s ^= (s << 17) & MASK63
    return s & MASK63


@numba.njit(cache=True)
def _rollout(noise, state, free0, ll0, g0, off, vid, e, lat, cnt, ref, nu, uz, uo, clr, rear, ptr, free, ll, out):
    """One greedy sequence: the lane head with the least arrival (+ noise·U[0,1) when
    noise > 0) next, ties by vehicle index. Returns (cost, feasible, rng state)."""
    L = ptr.shape[0]
    ptr[:] = 0
    free[:] = free0
    ll[:] = ll0
    g = g0
    ok = True
    for q in range(out.shape[0]):
        best_l = -1
        best_key = INF
        best_a = INF
        for l in range(L):
            p = off[l] + ptr[l]
            if p == off[l + 1]:
                continue
            a = _arrive(p, free, ll[l], e, nu, uz, uo, rear)
            key = a
            if noise > 0.0:
                state = _xorshift(state)
                key += noise * ((state >> 11) / 4503599627370496.0)
            if best_l < 0 or key < best_key or (key == best_key and vid[p] < vid[off[best_l] + ptr[best_l]]):
                best_l, best_key, best_a = l, key, a
        p = off[best_l] + ptr[best_l]
        a = best_a
        if a > lat[p]:
            ok = False
        _occupy(p, a, free, nu, uz, uo, clr)
        if a > ll[best_l]:
            ll[best_l] = a
        if cnt[p]:
            g += a - ref[p]
        ptr[best_l] += 1
        out[q] = p
    return g, ok, state


@numba.njit(cache=True)
def _moved(best, q, r, trial):
    """trial = best with the CAV at q moved to position r."""
    n = best.shape[0]
    k = 0
    for s in range(n):
        if s == q:
            continue
        if k == r:
            trial[k] = best[q]
            k += 1
        trial[k] = best[s]
        k += 1
    if k == r:
        trial[k] = best[q]


@numba.njit(cache=True)
def _improve(
    best, best_g, free0, ll0, g0, lane_of, e, lat, cnt, ref, nu, uz, uo, clr, rear, free, ll, trial, passes, work
):
    """Best-reinsertion local search: move one CAV to its best position between its lane
    neighbours, keep improvements, repeat, for at most `work` CAV placements. Returns
    (cost, sequences walked)."""
    n = best.shape[0]
    walks = 0
    for _ in range(passes):
        improved = False
        for q in range(n):
            if walks * n > work:
                return best_g, walks
            l = lane_of[best[q]]
            lo = q
            while lo > 0 and lane_of[best[lo - 1]] != l:
                lo -= 1
            hi = q
            while hi < n - 1 and lane_of[best[hi + 1]] != l:
                hi += 1
            bq = -1
            bg = best_g
            for r in range(lo, hi + 1):
                if r == q:
                    continue
                _moved(best, q, r, trial)
                g, ok = _walk(trial, free0, ll0, g0, lane_of, e, lat, cnt, ref, nu, uz, uo, clr, rear, free, ll)
                walks += 1
                if ok and g < bg - TOL:
                    bg = g
                    bq = r
            if bq >= 0:
                _moved(best, q, bq, trial)
                best[:] = trial
                best_g = bg
                improved = True
        if not improved:
            break
    return best_g, walks


@numba.njit(cache=True)
def _beam(width, free0, ll0, g0, P, S, W):
    """Beam search guided by the lower bound: keep the `width` partial sequences with the
    least bound at each depth (ties: cost, then vehicle index; equal states once), the
    incumbent prunes. Returns the complete sequences reached."""
    (
        off,
        soff,
        vid,
        lane_of,
        e,
        lat,
        cnt,
        ref,
        clr,
        nu,
        uz,
        uo,
        thr,
        pmin,
        radix,
        rear,
        use_res,
        part,
        by_bound,
        use_memo,
        floors,
    ) = P
    fs, ist, seq, best_seq, F_ptr, F_free, F_ll, F_g, F_code, F_nch, F_next, F_chl, F_cha, F_chb = S
    rel, relp, nrel, xs, taken, free2, ll2, ptr2, vec, free, ll, out, trial, hint = W
    n = best_seq.shape[0]
    L = ll0.shape[0]
    R = free0.shape[0]
    C = width
    b_ptr = np.zeros((2, width, L), dtype=np.int64)
    b_free = np.empty((2, width, R))
    b_ll = np.empty((2, width, L))
    b_g = np.zeros((2, width))
    b_code = np.zeros((2, width), dtype=np.int64)
    b_seq = np.zeros((2, width, n), dtype=np.int64)
    c_b = np.empty(C)
    c_g = np.empty(C)
    c_v = np.empty(C, dtype=np.int64)
    c_src = np.empty(C, dtype=np.int64)
    c_l = np.empty(C, dtype=np.int64)
    c_a = np.empty(C)
    c_code = np.empty(C, dtype=np.int64)
    b_free[0, 0] = free0
    b_ll[0, 0] = ll0
    b_g[0, 0] = g0
    m = 1
    cur = 0
    for depth in range(n):
        k = 0  # candidates kept sorted by (bound, cost, vehicle), at most `width`
        for s_ in range(m):
            for l in range(L):
                p = off[l] + b_ptr[cur, s_, l]
                if p == off[l + 1]:
                    continue
                a = _arrive(p, b_free[cur, s_], b_ll[cur, s_, l], e, nu, uz, uo, rear)
                if a > lat[p]:
                    continue
                g = b_g[cur, s_]
                if cnt[p]:
                    g += a - ref[p]
                code = b_code[cur, s_] + radix[l]
                if depth + 1 == n:
                    b = g
                else:
                    free2[:] = b_free[cur, s_]
                    _occupy(p, a, free2, nu, uz, uo, clr)
                    ll2[:] = b_ll[cur, s_]
                    if a > ll2[l]:
                        ll2[l] = a
                    ptr2[:] = b_ptr[cur, s_]
                    ptr2[l] += 1
                    b = _bound(
                        ptr2,
                        free2,
                        ll2,
                        g,
                        fs[0] - TOL,
                        off,
                        e,
                        lat,
                        cnt,
                        ref,
                        nu,
                        uz,
                        uo,
                        rear,
                        pmin,
                        use_res,
                        part,
                        rel,
                        relp,
                        nrel,
                        xs,
                        taken,
                        hint,
                    )
                if b >= fs[0] - TOL:
                    continue
                dup = False
                for j in range(k):
                    if c_code[j] == code and abs(c_b[j] - b) <= TOL and abs(c_g[j] - g) <= TOL:
                        dup = True
                        break
                if dup:
                    continue
                j = k
                while j > 0 and (
                    c_b[j - 1] > b
                    or (c_b[j - 1] == b and (c_g[j - 1] > g or (c_g[j - 1] == g and c_v[j - 1] > vid[p])))
                ):
                    j -= 1
                if j >= width:
                    continue
                last = k if k < width else width - 1
                for q in range(last, j, -1):
                    c_b[q], c_g[q], c_v[q], c_src[q], c_l[q], c_a[q], c_code[q] = (
                        c_b[q - 1],
                        c_g[q - 1],
                        c_v[q - 1],
                        c_src[q - 1],
                        c_l[q - 1],
                        c_a[q - 1],
                        c_code[q - 1],
                    )
                c_b[j], c_g[j], c_v[j], c_src[j], c_l[j], c_a[j], c_code[j] = b, g, vid[p], s_, l, a, code
                if k < width:
                    k += 1
        if k == 0:
            return 0
        nxt = 1 - cur
        for j in range(k):
            s_, l, a = c_src[j], c_l[j], c_a[j]
            p = off[l] + b_ptr[cur, s_, l]
            b_ptr[nxt, j] = b_ptr[cur, s_]
            b_ptr[nxt, j, l] += 1
            b_free[nxt, j] = b_free[cur, s_]
            _occupy(p, a, b_free[nxt, j], nu, uz, uo, clr)
            b_ll[nxt, j] = b_ll[cur, s_]
            if a > b_ll[nxt, j, l]:
                b_ll[nxt, j, l] = a
            b_g[nxt, j] = c_g[j]
            b_code[nxt, j] = c_code[j]
            b_seq[nxt, j, :depth] = b_seq[cur, s_, :depth]
            b_seq[nxt, j, depth] = p
        m = k
        cur = nxt
    # complete sequences, best first: the first one beats the incumbent (it passed the cut)
    fs[0] = b_g[cur, 0]
    best_seq[:] = b_seq[cur, 0]
    ist[I_FOUND] = 1
    return m


@numba.njit(cache=True)
def _seed(ref_seq, rollouts, passes, work, free0, ll0, g0, P, S, W):
    """Incumbent: the reference, the greedy sequence, randomised rollouts, local search."""
    (
        off,
        soff,
        vid,
        lane_of,
        e,
        lat,
        cnt,
        ref,
        clr,
        nu,
        uz,
        uo,
        thr,
        pmin,
        radix,
        rear,
        use_res,
        part,
        by_bound,
        use_memo,
        floors,
    ) = P
    fs, ist, seq, best_seq, F_ptr, F_free, F_ll, F_g, F_code, F_nch, F_next, F_chl, F_cha, F_chb = S
    rel, relp, nrel, xs, taken, free2, ll2, ptr2, vec, free, ll, out, trial, hint = W
    ptr = ptr2
    n = out.shape[0]
    evaluated = 0
    if ref_seq.shape[0] == n:
        g, ok = _walk(ref_seq, free0, ll0, g0, lane_of, e, lat, cnt, ref, nu, uz, uo, clr, rear, free, ll)
        evaluated += 1
        if ok and g < fs[0] - TOL:
            fs[0] = g
            best_seq[:] = ref_seq
            ist[I_FOUND] = 1
    state = SEED
    for r in range(rollouts + 1):
        noise = 0.0 if r == 0 else rear * (0.25 + 2.0 * (r % 8) / 7.0)
        g, ok, state = _rollout(
            noise, state, free0, ll0, g0, off, vid, e, lat, cnt, ref, nu, uz, uo, clr, rear, ptr, free, ll, out
        )
        evaluated += 1
        if ok and g < fs[0] - TOL:
            fs[0] = g
            best_seq[:] = out
            ist[I_FOUND] = 1
    if passes > 0 and ist[I_FOUND] == 1:
        g, walks = _improve(
            best_seq,
            fs[0],
            free0,
            ll0,
            g0,
            lane_of,
            e,
            lat,
            cnt,
            ref,
            nu,
            uz,
            uo,
            clr,
            rear,
            free,
            ll,
            trial,
            passes,
            work,
        )
        fs[0] = g
        evaluated += walks
    ist[I_EVAL] += evaluated


# ---------------------------------------------------------------- dominance table


@numba.njit(cache=True)
def _slot(code, mask):
    x = code ^ (code >> 29)
    x = (x * 0x2545F4914F6CDD1D) & MASK63
    x ^= x >> 32
    return x & mask


@numba.njit(cache=True)
def _dominated(code, g, vec, ist, M):
    """True when a stored state of pointer code `code` dominates (g, vec); otherwise store
    (g, vec) and drop the stored states it dominates."""
    tab_key, tab_head, ent_g, ent_vec, ent_next = M
    D = vec.shape[0]
    mask = tab_key.shape[0] - 1
    h = _slot(code, mask)
    while True:
        k = tab_key[h]
        if k == -1:
            tab_key[h] = code
            tab_head[h] = -1
            ist[I_KEYS] += 1
            break
        if k == code:
            break
        h = (h + 1) & mask
    en = tab_head[h]
    while en != -1:
        if ent_g[en] <= g + TOL:
            dom = True
            for x in range(D):
                if ent_vec[en, x] > vec[x]:
                    dom = False
                    break
            if dom:
                return True
        en = ent_next[en]
    prev = -1
    en = tab_head[h]
    while en != -1:
        nxt = ent_next[en]
        gone = g <= ent_g[en] + TOL
        if gone:
            for x in range(D):
                if vec[x] > ent_vec[en, x]:
                    gone = False
                    break
        if gone:  # the new state dominates it: unlink, recycle
            if prev == -1:
                tab_head[h] = nxt
            else:
                ent_next[prev] = nxt
            ent_next[en] = ist[I_FREE]
            ist[I_FREE] = en
        else:
            prev = en
        en = nxt
    en = ist[I_FREE]
    if en >= 0:
        ist[I_FREE] = ent_next[en]
    else:
        en = ist[I_ENTS]
        ist[I_ENTS] += 1
    ent_g[en] = g
    ent_vec[en, :] = vec
    ent_next[en] = tab_head[h]
    tab_head[h] = en
    return False


@numba.njit(cache=True)
def _rehash(tab_key, tab_head, new_key, new_head):
    mask = new_key.shape[0] - 1
    new_key[:] = -1
    for s in range(tab_key.shape[0]):
        k = tab_key[s]
        if k == -1:
            continue
        h = _slot(k, mask)
        while new_key[h] != -1:
            h = (h + 1) & mask
        new_key[h] = k
        new_head[h] = tab_head[s]


# ---------------------------------------------------------------- the search


@numba.njit(cache=True)
def _expand(
    c,
    off,
    vid,
    e,
    lat,
    cnt,
    ref,
    nu,
    uz,
    uo,
    clr,
    rear,
    pmin,
    use_res,
    part,
    by_bound,
    fs,
    ist,
    seq,
    best_seq,
    F_ptr,
    F_free,
    F_ll,
    F_g,
    F_nch,
    F_next,
    F_chl,
    F_cha,
    F_chb,
    ptr2,
    free2,
    ll2,
    rel,
    relp,
    nrel,
    xs,
    taken,
    hint,
):
    """List the children of the node in frame c with their bounds, best first; leaves
    (complete sequences) update the incumbent instead."""
    L = F_ptr.shape[1]
    n = seq.shape[0]
    nch = 0
    for l in range(L):
        p = off[l] + F_ptr[c, l]
        if p == off[l + 1]:
            continue
        a = _arrive(p, F_free[c], F_ll[c, l], e, nu, uz, uo, rear)
        g = F_g[c]
        if cnt[p]:
            g += a - ref[p]
        if c + 1 == n:  # a complete sequence
            ist[I_LEAVES] += 1
            if g < fs[0] - TOL:
                fs[0] = g
                best_seq[:c] = seq[:c]
                best_seq[c] = p
                ist[I_FOUND] = 1
            continue
        free2[:] = F_free[c]
        _occupy(p, a, free2, nu, uz, uo, clr)
        ll2[:] = F_ll[c]
        if a > ll2[l]:
            ll2[l] = a
        ptr2[:] = F_ptr[c]
        ptr2[l] += 1
        ist[I_NODES] += 1
        b = _bound(
            ptr2,
            free2,
            ll2,
            g,
            fs[0] - TOL,
            off,
            e,
            lat,
            cnt,
            ref,
            nu,
            uz,
            uo,
            rear,
            pmin,
            use_res,
            part,
            rel,
            relp,
            nrel,
            xs,
            taken,
            hint,
        )
        if b >= fs[0] - TOL:
            continue
        j = nch  # insertion into the sorted child list
        while j > 0:
            lj = F_chl[c, j - 1]
            aj = F_cha[c, j - 1]
            before = aj < a or (aj == a and vid[off[lj] + F_ptr[c, lj]] < vid[p])
            if by_bound:
                bj = F_chb[c, j - 1]
                before = bj < b or (bj == b and before)
            if before:
                break
            F_chl[c, j] = lj
            F_cha[c, j] = aj
            F_chb[c, j] = F_chb[c, j - 1]
            j -= 1
        F_chl[c, j] = l
        F_cha[c, j] = a
        F_chb[c, j] = b
        nch += 1
    F_nch[c] = nch
    F_next[c] = 0


@numba.njit(cache=True)
def _run(limit, P, S, W, M):
    """Continue the depth-first search for at most `limit` more nodes. Returns DONE
    (finished), MORE (limit reached) or GROW (the dominance table needs room first)."""
    (
        off,
        soff,
        vid,
        lane_of,
        e,
        lat,
        cnt,
        ref,
        clr,
        nu,
        uz,
        uo,
        thr,
        pmin,
        radix,
        rear,
        use_res,
        part,
        by_bound,
        use_memo,
        floors,
    ) = P
    fs, ist, seq, best_seq, F_ptr, F_free, F_ll, F_g, F_code, F_nch, F_next, F_chl, F_cha, F_chb = S
    rel, relp, nrel, xs, taken, free2, ll2, ptr2, vec, free, ll, out, trial, hint = W
    tab_key, ent_g = M[0], M[2]
    L = F_ptr.shape[1]
    R = F_free.shape[1]
    start = ist[I_NODES]
    while True:
        d = ist[I_DEPTH]
        if d < 0:
            return DONE
        if ist[I_NODES] - start >= limit:
            return MORE
        full = 2 * (ist[I_KEYS] + 1) > tab_key.shape[0] or (ist[I_FREE] < 0 and ist[I_ENTS] >= ent_g.shape[0])
        if use_memo and full:
            return GROW
        j = F_next[d]
        if j >= F_nch[d] or (by_bound and F_chb[d, j] >= fs[0] - TOL):
            ist[I_DEPTH] = d - 1  # this node is finished
            continue
        F_next[d] = j + 1
        if F_chb[d, j] >= fs[0] - TOL:
            continue
        l = F_chl[d, j]
        a = F_cha[d, j]
        p = off[l] + F_ptr[d, l]
        c = d + 1
        F_ptr[c] = F_ptr[d]
        F_ptr[c, l] += 1
        F_free[c] = F_free[d]
        _occupy(p, a, F_free[c], nu, uz, uo, clr)
        F_ll[c] = F_ll[d]
        if a > F_ll[c, l]:
            F_ll[c, l] = a
        g = F_g[d]
        if cnt[p]:
            g += a - ref[p]
        F_g[c] = g
        F_code[c] = F_code[d] + radix[l]
        seq[d] = p
        if use_memo:
            # clipped state: values below what a remaining CAV can read never bind
            for z in range(R):
                vec[z] = INF
            for l2 in range(L):
                row = soff[l2] + F_ptr[c, l2]
                for z in range(R):
                    if thr[row, z] < vec[z]:
                        vec[z] = thr[row, z]
            for z in range(R):
                tz = vec[z]
                if tz == INF:
                    vec[z] = -INF
                elif F_free[c, z] > tz:
                    vec[z] = F_free[c, z]
            for l2 in range(L):
                k = off[l2] + F_ptr[c, l2]
                if k == off[l2 + 1]:
                    vec[R + l2] = -INF
                else:
                    floor = floors[k]
                    x = F_ll[c, l2]
                    vec[R + l2] = x if x > floor else floor
            if _dominated(F_code[c], g, vec, ist, M):
                continue
        _expand(
            c,
            off,
            vid,
            e,
            lat,
            cnt,
            ref,
            nu,
            uz,
            uo,
            clr,
            rear,
            pmin,
            use_res,
            part,
            by_bound,
            fs,
            ist,
            seq,
            best_seq,
            F_ptr,
            F_free,
            F_ll,
            F_g,
            F_nch,
            F_next,
            F_chl,
            F_cha,
            F_chb,
            ptr2,
            free2,
            ll2,
            rel,
            relp,
            nrel,
            xs,
            taken,
            hint,
        )
        ist[I_DEPTH] = c


@numba.njit(cache=True)
def _open_bound(S):
    """min(incumbent, bounds of the children not visited yet): a lower bound on the optimum."""
    fs, ist, seq, best_seq, F_ptr, F_free, F_ll, F_g, F_code, F_nch, F_next, F_chl, F_cha, F_chb = S
    b = fs[0]
    for d in range(ist[I_DEPTH] + 1):
        for j in range(F_next[d], F_nch[d]):
            if F_chb[d, j] < b:
                b = F_chb[d, j]
    return b


@numba.njit(cache=True)
def _root(free0, ll0, g0, P, S, W):
    """The root (after the seeds): its bound, and its children when it can beat the
    incumbent. Returns the root bound."""
    (
        off,
        soff,
        vid,
        lane_of,
        e,
        lat,
        cnt,
        ref,
        clr,
        nu,
        uz,
        uo,
        thr,
        pmin,
        radix,
        rear,
        use_res,
        part,
        by_bound,
        use_memo,
        floors,
    ) = P
    fs, ist, seq, best_seq, F_ptr, F_free, F_ll, F_g, F_code, F_nch, F_next, F_chl, F_cha, F_chb = S
    rel, relp, nrel, xs, taken, free2, ll2, ptr2, vec, free, ll, out, trial, hint = W
    n = seq.shape[0]
    if n == 0:
        return fs[0]
    F_ptr[0, :] = 0
    F_free[0] = free0
    F_ll[0] = ll0
    F_g[0] = g0
    ist[I_NODES] = 1
    root = _bound(
        F_ptr[0],
        free0,
        ll0,
        g0,
        fs[0] - TOL,
        off,
        e,
        lat,
        cnt,
        ref,
        nu,
        uz,
        uo,
        rear,
        pmin,
        use_res,
        part,
        rel,
        relp,
        nrel,
        xs,
        taken,
        hint,
    )
    if root < fs[0] - TOL:
        _expand(
            0,
            off,
            vid,
            e,
            lat,
            cnt,
            ref,
            nu,
            uz,
            uo,
            clr,
            rear,
            pmin,
            use_res,
            part,
            by_bound,
            fs,
            ist,
            seq,
            best_seq,
            F_ptr,
            F_free,
            F_ll,
            F_g,
            F_nch,
            F_next,
            F_chl,
            F_cha,
            F_chb,
            ptr2,
            free2,
            ll2,
            rel,
            relp,
            nrel,
            xs,
            taken,
            hint,
        )
        ist[I_DEPTH] = 0
    return root


# ---------------------------------------------------------------- driver (Python)


def _pack(lanes, free0, ll0, rear, n_res, *, mirror, dominance):
    """The problem tuple P (indices as unpacked in the kernels) for lane position data `lanes`."""
    L = len(lanes)
    sizes = [len(v) for v in lanes]
    n = sum(sizes)
    R = max(int(n_res), 1)
    U = max(1, max((len(x[5]) for v in lanes for x in v), default=1))
    flat = [x for v in lanes for x in v]
    off = np.zeros(L + 1, dtype=np.int64)
    off[1:] = np.cumsum(sizes)
    soff = off[:-1] + np.arange(L, dtype=np.int64)
    vid = np.array([x[0] for x in flat], dtype=np.int64)
    lane_of = np.repeat(np.arange(L, dtype=np.int64), sizes)
    e = np.array([x[1] for x in flat], dtype=np.float64)
    lat = np.array([x[2] for x in flat], dtype=np.float64)
    cnt = np.array([bool(x[3]) for x in flat], dtype=np.bool_)
    ref = np.array([x[4] for x in flat], dtype=np.float64)
    clr = np.array([x[6] for x in flat], dtype=np.float64)
    nu = np.array([len(x[5]) for x in flat], dtype=np.int64)
    uz = np.zeros((n, U), dtype=np.int64)
    uo = np.zeros((n, U))
    pmin = [INF] * R  # least clearance among the users of each resource
    for p, x in enumerate(flat):
        for u, (z, o) in enumerate(x[5]):
            uz[p, u] = z
            uo[p, u] = o
            if x[6] < pmin[z]:
                pmin[z] = x[6]
    # every node's CAV p arrives no earlier than base[p], its lane bound at the root: the
    # dominance test clips free times below min(base + o) over the remaining users and a
    # lane's last arrival below base[head] − rear (the reference clips with σ̂ instead)
    free0 = list(free0) if n_res else [-INF] * R
    base = [x[1] for x in flat]
    if not mirror:
        for l in range(L):
            prev = ll0[l] + rear
            for p in range(int(off[l]), int(off[l + 1])):
                a = base[p] if base[p] > prev else prev
                for z, o in flat[p][5]:
                    t = free0[z] - o
                    if t > a:
                        a = t
                base[p] = a
                prev = a + rear
    floor = np.array(base) - rear
    thr = []  # row soff[l] + k: the clipping thresholds at lane pointer k
    for l in range(L):
        rows = [[INF] * R]
        for p in range(int(off[l + 1]) - 1, int(off[l]) - 1, -1):
            row = list(rows[-1])
            for z, o in flat[p][5]:
                t = base[p] + o
                if t < row[z]:
                    row[z] = t
            rows.append(row)
        thr.extend(reversed(rows))
    thr = np.array(thr, dtype=np.float64).reshape(n + L, R)
    radix = np.ones(L, dtype=np.int64)
    size = 1
    for l in range(L):
        radix[l] = size
        size *= sizes[l] + 1
    use_res = bool(cnt.all())
    use_memo = bool(dominance and size < CODE_LIMIT)
    return (
        off,
        soff,
        vid,
        lane_of,
        e,
        lat,
        cnt,
        ref,
        clr,
        nu,
        uz,
        uo,
        thr,
        np.array(pmin),
        radix,
        float(rear),
        use_res,
        not mirror,
        not mirror,
        use_memo,
        floor,
    )


def search(
    lanes,
    free0,
    ll0,
    g0,
    rear,
    n_res,
    reference_free,
    deadline,
    *,
    mirror=False,
    rollouts=ROLLOUTS,
    passes=PASSES,
    beam_after=BEAM_AFTER,
    beam_work=BEAM_WORK,
    dominance=True,
    chunk_s=0.002,
    slots_log2=12,
    node_limit=0,
):
    """Branch and bound over the lane interleavings of the free CAVs.

    `lanes`: per lane, tuples (vehicle, σ̂, latest + EPS, counted, reference, uses,
    clearance), nearest first; `free0`/`ll0`: the state after the fixed prefix (the lane
    last arrival per entry of `lanes`), `g0` its cost; `reference_free`: the reference
    free part (vehicle indices); `deadline`: perf_counter time to stop at (inf: none);
    `node_limit` > 0 stops after about that many nodes (deterministic budget).
    Returns (free part or None, cost, finished, sequences evaluated, nodes, bound).
    """
    P = _pack(lanes, free0, ll0, rear, n_res, mirror=mirror, dominance=dominance)
    if mirror:
        rollouts = passes = beam_after = 0
    n = P[2].shape[0]
    L = P[0].shape[0] - 1
    R = P[13].shape[0]
    U = P[10].shape[1]
    pos = {int(v): k for k, v in enumerate(P[2])}
    ref_seq = np.array([pos[i] for i in reference_free if i in pos], dtype=np.int64)
    if len(ref_seq) != n or len(set(reference_free)) != n:
        ref_seq = np.zeros(0, dtype=np.int64)
    S = _state(n, L, R)
    fs, ist = S[0], S[1]
    W = _workspace(n, L, R, U)
    free0a = np.asarray(free0, dtype=np.float64) if n_res else np.full(R, -INF)
    ll0a = np.asarray(ll0, dtype=np.float64)
    _seed(ref_seq, int(rollouts), int(passes), WORK_CAP, free0a, ll0a, float(g0), P, S, W)
    _root(free0a, ll0a, float(g0), P, S, W)
    finished = True
    if ist[I_DEPTH] >= 0:
        slots = 1 << slots_log2
        M = (
            np.full(slots, -1, dtype=np.int64),
            np.full(slots, -1, dtype=np.int64),
            np.empty(slots // 2),
            np.empty((slots // 2, R + L)),
            np.empty(slots // 2, dtype=np.int64),
        )
        timed = deadline != INF
        limit = max(16, 4096 // max(n, 1)) if timed else 1 << 40  # first chunk: well under a ms
        if node_limit > 0:
            limit = min(limit, node_limit)
        if beam_after > 0:
            limit = min(limit, beam_after)
        while True:
            t0 = time.perf_counter()
            n0 = ist[I_NODES]
            status = _run(limit, P, S, W, M)
            if status == DONE:
                break
            if status == GROW:
                M = _grow(M, ist)
            if node_limit > 0 and ist[I_NODES] >= node_limit:
                finished = False
                break
            if beam_after > 0 and ist[I_NODES] >= beam_after:  # a hard one: a better incumbent pays
                width = min(64, max(4, beam_work // max(n * L, 1)))
                ist[I_EVAL] += _beam(width, free0a, ll0a, float(g0), P, S, W)
                beam_after = 0
            if timed:
                now = time.perf_counter()
                if now >= deadline:
                    finished = False
                    break
                done = ist[I_NODES] - n0
                if done > 0 and now > t0:  # next chunk: about chunk_s of work, not past the deadline
                    limit = int(max(64.0, min(done / (now - t0) * min(chunk_s, deadline - now), 1e9)))
            else:
                limit = 1 << 40
            if node_limit > 0:
                limit = max(1, min(limit, node_limit - int(ist[I_NODES])))
            if beam_after > 0:  # stop exactly there, whatever the chunking: deterministic
                limit = max(1, min(limit, beam_after - int(ist[I_NODES])))
    bound = fs[0] if finished else _open_bound(S)
    best = [int(P[2][q]) for q in S[3]] if ist[I_FOUND] else None
    return best, float(fs[0]), finished, int(ist[I_EVAL] + ist[I_LEAVES]), int(ist[I_NODES]), float(bound)


def _state(n, L, R):
    """The search state tuple S: incumbent cost, counters, sequences and the frame stack."""
    ist = np.zeros(8, dtype=np.int64)
    ist[I_FREE] = -1
    ist[I_DEPTH] = -1
    return (
        np.array([INF]),
        ist,
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),  # seq, best_seq
        np.zeros((n + 1, L), dtype=np.int64),
        np.empty((n + 1, R)),
        np.empty((n + 1, L)),  # F_ptr, F_free, F_ll
        np.zeros(n + 1),
        np.zeros(n + 1, dtype=np.int64),  # F_g, F_code
        np.zeros(n + 1, dtype=np.int64),
        np.zeros(n + 1, dtype=np.int64),  # F_nch, F_next
        np.zeros((n + 1, L), dtype=np.int64),
        np.zeros((n + 1, L)),
        np.zeros((n + 1, L)),
    )  # F_chl, F_cha, F_chb


def _workspace(n, L, R, U):
    """The scratch tuple W (no state survives between two kernel calls)."""
    return (
        np.empty((R, n * U + 1)),
        np.zeros((R, n * U + 1), dtype=np.int64),  # rel, relp
        np.zeros(R, dtype=np.int64),
        np.zeros(R),
        np.zeros(max(n, 1), dtype=np.bool_),  # nrel, xs, taken
        np.empty(R),
        np.empty(L),
        np.zeros(L, dtype=np.int64),
        np.empty(R + L),  # free2, ll2, ptr2, vec
        np.empty(R),
        np.empty(L),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),  # free, ll, out, trial
        np.zeros(1, dtype=np.int64),
    )  # hint: the resource to try first in the next bound


def _grow(M, ist):
    """Double the dominance table or the state pool (or clear both at the cap)."""
    tab_key, tab_head, ent_g, ent_vec, ent_next = M
    if 2 * (ist[I_KEYS] + 1) > tab_key.shape[0] and tab_key.shape[0] < MAX_SLOTS:
        new_key = np.empty(2 * tab_key.shape[0], dtype=np.int64)
        new_head = np.full(2 * tab_key.shape[0], -1, dtype=np.int64)
        _rehash(tab_key, tab_head, new_key, new_head)
        tab_key, tab_head = new_key, new_head
    if ist[I_FREE] < 0 and ist[I_ENTS] >= ent_g.shape[0] and ent_g.shape[0] < MAX_ENTRIES:
        m = ent_g.shape[0]
        ent_g = np.concatenate([ent_g, np.empty(m)])
        ent_vec = np.concatenate([ent_vec, np.empty_like(ent_vec)])
        ent_next = np.concatenate([ent_next, np.empty(m, dtype=np.int64)])
    if 2 * (ist[I_KEYS] + 1) > tab_key.shape[0] or (ist[I_FREE] < 0 and ist[I_ENTS] >= ent_g.shape[0]):
        tab_key[:] = -1  # at the cap: forget every stored state (loses pruning, never exactness)
        ist[I_KEYS] = 0
        ist[I_ENTS] = 0
        ist[I_FREE] = -1
    return tab_key, tab_head, ent_g, ent_vec, ent_next


def warm() -> None:
    """Run every compiled function once on a tiny problem (compiles, or loads numba's cache)."""
    lanes = [
        [(0, 1.0, 9.0, True, 0.5, ((0, 0.0), (1, 0.3)), 1.5), (2, 2.0, 9.0, True, 1.0, ((0, 0.0),), 1.5)],
        [(1, 1.2, 9.0, True, 0.8, ((1, 0.0), (2, 0.3)), 2.5), (3, 2.5, 9.0, True, 2.0, ((2, 0.0),), 1.5)],
        [(4, 0.5, 9.0, True, 0.1, ((2, 0.0), (0, 0.4)), 1.5)],
    ]
    args = (lanes, [-INF, 0.5, -INF], [-INF, 0.0, -INF], 0.0, 1.5, 3, [0, 1, 2, 3, 4])
    for mirror in (False, True):
        search(*args, INF, mirror=mirror, rollouts=4, slots_log2=1)
    search(*args, time.perf_counter() + 1.0, rollouts=4, slots_log2=1)
    P = _pack(lanes, args[1], args[2], 1.5, 3, mirror=False, dominance=True)
    S = _state(5, 3, 3)
    _beam(4, np.array(args[1]), np.array(args[2]), 0.0, P, S, _workspace(5, 3, 3, 2))  # for hard problems only
    _open_bound(S)  # for stopped searches only
