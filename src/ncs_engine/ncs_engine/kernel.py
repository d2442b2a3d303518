"""The compiled episode kernel: one lane at a time, one sampling period per step, lanes in parallel.

It composes the objects of the model packages: the plant's :class:`~ncs_plant.PeriodResponse`
(the responses of :class:`~ncs_plant.DiscretePlant` over one sampling period), each lane's
:class:`~ncs_controller.DiscreteController` matrices, and the channel schedule functions of
:mod:`ncs_netem.channel` (called, not re-implemented).

Per lane the network's timing is drawn first (it does not depend on signal values) and turned
into what each sampling period needs (:func:`_instants`: the measurement the controller holds,
the first command to reach the plant in the period and its tick offset), so the loop does not
search. Then the lane is stepped period by period: sensor sample, controller, the input steps
that land in the period, the plant's end state from the period responses (one update per
period instead of ``m`` dependent ticks) and the cost of the period's ticks.

The cost: with all metrics, or when more than one input step lands in the period, the output of
every tick is formed and its cost added (one partial sum per tick position). For J alone, a
period whose error cannot change sign (its distance from zero at the first tick exceeds a bound
on how far the output can move in the period) has a time-weighted absolute error that is the
signed one, a linear function of the period's inputs with precomputed weights; the ticks are
then not formed at all. The result differs from the tick-by-tick sum by rounding only (tests
compare both with the packet-level reference loop).

The common case (one or two modal plant states, a modal controller, J only) runs in
:func:`_periods_small`, a loop small enough that its state stays in registers.

Lanes never mix: lane ``i``'s arithmetic is the same whatever chunk or thread it runs in, so a
seed gives the same trajectory bit for bit whatever the batch. A lane that diverges stops there
(its cost is the divergence penalty).

For the common case, :mod:`ncs_engine.lockstep` runs the same operations in C, four lanes per
vector, with the same numbers bit for bit; a change here must be made there too
(``tests/test_lockstep.py`` compares the two).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from ncs_netem.channel import packet_arrivals, receiver_events

#: Digest of the compiled callees' sources (:mod:`ncs_core.compiled`): renewed by
#: ``scripts/restamp_compiled.py`` whenever they change, so that numba's cache of this file is not
#: reused with their old code.
CALLEES_SHA256 = "0687ef9784591705b196901cebcad81a75949432a21d2cdeaa95c9ea33beb170"

BIG = np.int64(1) << np.int64(62)
#: The closed-form ITAE of a period is used when |e| at its first tick exceeds SAFE x the bound on
#: how far the output moves in it (the margin covers the rounding of the bound itself; an error
#: already at rounding level contributes below 1e-12 of J either way).
SAFE = 1.0 + 1e-9
N_METRICS = 8
#: Lanes per parallel work item (buffers are allocated, and a schedule shared, within one).
CHUNK = 16


@njit(cache=True, inline="always")
def _floor_div(a, fm, inv_m):
    """``a // m`` for ``0 <= a < 2**50`` without a division: the product with ``1/m`` is within
    one of the quotient, and two comparisons correct it."""
    m = np.int64(fm)
    q = np.int64(np.float64(a) * inv_m)
    q = q + 1 if (q + 1) * m <= a else q
    return q - 1 if q * m > a else q


@njit(cache=True)
def _instants(m, K, d, sc_t, sc_qi, ca_t, ca_qi, n_ca, sched, ovt):
    """Turn the receivers' events into what each sampling period needs, without searching.

    ``sched[k, 0]``: 1 + the stamp of the measurement the controller holds at instant ``k``
    (0: none yet). ``sched[k, 1], sched[k, 2]``: the first command to reach the plant (after the
    transport delay ``d``) inside period ``k``: tick offset and stamp, or ``m, -1`` if none.
    Later ones in the same period go to ``ovt`` rows ``(k, offset, stamp)`` in order, ended by a
    row with ``k = BIG``; ``sched[k, 3]`` is 1 for a period with such rows (the caller also sets
    it for the period where the load disturbance starts).
    """
    fm = np.float64(m)
    inv_m = 1.0 / fm
    for k in range(K):
        sched[k, 0] = -1
        sched[k, 1] = m
        sched[k, 2] = -1
        sched[k, 3] = 0
    i = 0
    while sc_t[i] < BIG:
        q = sc_qi[i]
        kk = _floor_div(sc_t[i] + m - 1, fm, inv_m)  # first instant at or after the arrival tick
        if kk < K:
            sched[kk, 0] = q + 1  # events are in tick order: the last one of an instant wins
        i += 1
    prev = np.int64(0)
    for k in range(K):
        hk = sched[k, 0]
        prev = hk if hk >= 0 else prev
        sched[k, 0] = prev
    n_ov = 0
    prev_k = np.int64(-1)
    for i in range(n_ca):
        q = ca_qi[i]
        tp = ca_t[i] + d
        kp = _floor_div(tp, fm, inv_m)
        if kp >= K:
            break
        off = tp - kp * m
        if kp != prev_k:
            sched[kp, 1] = off
            sched[kp, 2] = q
            prev_k = kp
        else:
            ovt[n_ov, 0] = kp
            ovt[n_ov, 1] = off
            ovt[n_ov, 2] = q
            sched[kp, 3] = 1
            n_ov += 1
    ovt[n_ov, 0] = BIG


@njit(cache=True, inline="always")
def _add_step(nx, m, CYoff, Send, yb, xn, off, dv):
    """Add a step ``dv`` of the plant input at tick offset ``off`` to the period's output and end state."""
    for i in range(off, m):
        yb[i] += CYoff[off, i] * dv
    for j in range(nx):
        xn[j] += Send[off, j] * dv


@njit(cache=True)
def _periods_small(K, m, h, Ts, r, y_bound, Dp, two, sp, W0ab, W1ab, CYab, CYoff, CP, offtab,
                   sched, ovt, ysx, uc, a_itae, idx, yb, dd, nc, cdg, csub, cb, cc, xc,
                   k_dist, o_dist, dist_size):
    """The period loop for the common case, kept small so that its state stays in registers:
    a modal plant of one or two states (``two``) whose modes all have an equilibrium, a
    bidiagonal (modal) controller, J only. Same arithmetic as the general loop of
    :func:`_run_lane`. ``sp[j]`` holds state ``j``'s ``C, CP[0], MP, Xeq, W0P, W1P, Phi^m, Sab_m``.
    Returns ``(t_div, ua, dist_on, x0, x1, s_isco, s_itae_lin)``."""
    c_0, cp0_0, mp_0, xq_0 = sp[0, 0], sp[0, 1], sp[0, 2], sp[0, 3]
    w0_0, w1_0, pm_0, sab_0 = sp[0, 4], sp[0, 5], sp[0, 6], sp[0, 7]
    c_1, cp0_1, mp_1, xq_1 = sp[1, 0], sp[1, 1], sp[1, 2], sp[1, 3]
    w0_1, w1_1, pm_1, sab_1 = sp[1, 4], sp[1, 5], sp[1, 6], sp[1, 7]
    x0 = 0.0
    x1 = 0.0
    ua = 0.0
    dist_on = 0.0
    s_isco = 0.0
    s_itae_lin = 0.0
    mm1 = 0.5 * m * (m - 1)
    p_ov = 0
    small = nc <= 2
    diag_c = True
    for i in range(nc):
        diag_c = diag_c and csub[i] == 0.0
    mid = (not small) and diag_c and nc <= 12
    cz = np.zeros((3, 12))
    if mid:
        for i in range(nc):
            cz[0, i] = cdg[i]
            cz[1, i] = cb[i]
            cz[2, i] = cc[i]
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = (
        cz[0, 0], cz[0, 1], cz[0, 2], cz[0, 3], cz[0, 4], cz[0, 5],
        cz[0, 6], cz[0, 7], cz[0, 8], cz[0, 9], cz[0, 10], cz[0, 11])
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = (
        cz[1, 0], cz[1, 1], cz[1, 2], cz[1, 3], cz[1, 4], cz[1, 5],
        cz[1, 6], cz[1, 7], cz[1, 8], cz[1, 9], cz[1, 10], cz[1, 11])
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11 = (
        cz[2, 0], cz[2, 1], cz[2, 2], cz[2, 3], cz[2, 4], cz[2, 5],
        cz[2, 6], cz[2, 7], cz[2, 8], cz[2, 9], cz[2, 10], cz[2, 11])
    z0 = z1 = z2 = z3 = z4 = z5 = z6 = z7 = z8 = z9 = z10 = z11 = 0.0
    xa = 0.0
    xb = 0.0
    ca0 = cdg[0] if nc > 0 else 0.0
    ca2 = cb[0] if nc > 0 else 0.0
    ca3 = cc[0] if nc > 0 else 0.0
    cb0 = cdg[1] if nc > 1 else 0.0
    cb1 = csub[1] if nc > 1 else 0.0
    cb2 = cb[1] if nc > 1 else 0.0
    cb3 = cc[1] if nc > 1 else 0.0
    for k in range(K):
        vp = ua + dist_on
        y = Dp * vp + c_0 * x0
        if two:
            y += c_1 * x1
        if abs(y) > y_bound or not np.isfinite(y):
            return k * Ts, ua, dist_on, x0, x1, s_isco, s_itae_lin
        ysx[k + 1] = y
        e = r - ysx[sched[k, 0]]
        if small:  # up to two states (integer PID): in registers, same arithmetic
            u = dd * e + ca3 * xa + cb3 * xb
            xb = cb0 * xb + cb1 * xa + cb2 * e
            xa = ca0 * xa + ca2 * e
        elif mid:  # up to twelve diagonal states (FOPID with 5th-order filters): in registers
            u = dd * e + (((c0 * z0 + c1 * z1) + (c2 * z2 + c3 * z3))
                          + ((c4 * z4 + c5 * z5) + (c6 * z6 + c7 * z7))
                          + ((c8 * z8 + c9 * z9) + (c10 * z10 + c11 * z11)))
            z0 = a0 * z0 + b0 * e
            z1 = a1 * z1 + b1 * e
            z2 = a2 * z2 + b2 * e
            z3 = a3 * z3 + b3 * e
            z4 = a4 * z4 + b4 * e
            z5 = a5 * z5 + b5 * e
            z6 = a6 * z6 + b6 * e
            z7 = a7 * z7 + b7 * e
            z8 = a8 * z8 + b8 * e
            z9 = a9 * z9 + b9 * e
            z10 = a10 * z10 + b10 * e
            z11 = a11 * z11 + b11 * e
        else:
            u = dd * e
            for i in range(nc):
                u += cc[i] * xc[i]
            for i in range(nc - 1, 0, -1):
                xc[i] = cdg[i] * xc[i] + csub[i] * xc[i - 1] + cb[i] * e
            if nc > 0:
                xc[0] = cdg[0] * xc[0] + cb[0] * e
        uc[k] = u
        s_isco += u * u
        off = sched[k, 1]
        q = sched[k, 2]
        u_new = uc[max(q, 0)]
        u_new = u_new if q >= 0 else ua
        dv = u_new - ua
        ua = u_new
        tf0 = np.float64(k * m)
        if sched[k, 3]:
            # rare: more commands land in this period, or the disturbance starts in it; build
            # every tick's output (superposition of the steps), then cost it
            for i in range(m):
                yi = CYab[i] * vp + CYoff[off, i] * dv + CP[i, 0] * x0
                if two:
                    yi += CP[i, 1] * x1
                yb[i] = yi
            n0 = pm_0 * x0 + sab_0 * vp + offtab[off, 4] * dv
            n1 = pm_1 * x1 + sab_1 * vp + offtab[off, 5] * dv
            while ovt[p_ov, 0] == k:
                o2 = ovt[p_ov, 1]
                u_new = uc[ovt[p_ov, 2]]
                dv2 = u_new - ua
                ua = u_new
                for i in range(o2, m):
                    yb[i] += CYoff[o2, i] * dv2
                n0 += offtab[o2, 4] * dv2
                n1 += offtab[o2, 5] * dv2
                p_ov += 1
            if k == k_dist:
                for i in range(o_dist, m):
                    yb[i] += CYoff[o_dist, i] * dist_size
                n0 += offtab[o_dist, 4] * dist_size
                n1 += offtab[o_dist, 5] * dist_size
                dist_on = dist_size
            for i in range(m):
                a_itae[i] += ((tf0 + idx[i]) * h) * abs(r - yb[i])
            x0 = n0
            x1 = n1
            continue
        # J only: if the error cannot change sign inside the period (its distance from zero at
        # the first tick exceeds how far the output can move), its time-weighted absolute
        # integral is the signed one, a linear function of the period's inputs (no tick loop)
        y0 = CYab[0] * vp + offtab[off, 0] * dv + cp0_0 * x0
        bound = offtab[off, 1] * abs(dv) + mp_0 * abs(x0 - xq_0 * vp)
        s0 = W0ab * vp + offtab[off, 2] * dv + w0_0 * x0
        s1 = W1ab * vp + offtab[off, 3] * dv + w1_0 * x0
        if two:
            y0 += cp0_1 * x1
            bound += mp_1 * abs(x1 - xq_1 * vp)
            s0 += w0_1 * x1
            s1 += w1_1 * x1
        e0 = r - y0
        if abs(e0) > SAFE * bound:
            sig = r * (m * tf0 + mm1) - (tf0 * s0 + s1)
            s_itae_lin += sig if e0 > 0.0 else -sig
        else:
            for i in range(m):
                yi = CYab[i] * vp + CYoff[off, i] * dv + CP[i, 0] * x0
                if two:
                    yi += CP[i, 1] * x1
                a_itae[i] += ((tf0 + idx[i]) * h) * abs(r - yi)
        if two:
            x1 = pm_1 * x1 + sab_1 * vp + offtab[off, 5] * dv
        x0 = pm_0 * x0 + sab_0 * vp + offtab[off, 4] * dv
    return -1.0, ua, dist_on, x0, x1, s_isco, s_itae_lin


@njit(cache=True)
def _run_lane(lane, new_sched, seeds,
              Pm, CP, CYab, CYoff, Sab_m, Send, Cp, Dp, d, p_modal,
              W0P, W1P, MP, W0ab, W1ab, Mres, W0off, W1off, Moff, Xeq,
              Ad, Bd, Cd, Dd, c_modal, cidx,
              m, K, h, Ts,
              sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex,
              ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex,
              r, dist_size, dist_tick,
              w1, w2, isco_applied, y_bound, penalty, full,
              metrics, counts, rec, rec_y, rec_u, rec_ua,
              keys, order, cnt, cnt2, sc_t, sc_qi, ca_t, ca_qi, sched, ovt, offtab, sp,
              ysx, uc, x, xn, yb, xc, xcn, cdg, csub, cb, cc, idx, a_itae, a_iae, a_ise, a_itse, a_istes):
    nx = Pm.shape[0]
    nc = Ad.shape[1]
    n_ticks = K * m
    T = K * Ts
    # ---- network schedules (value independent; kept from the previous lane if same seed) ----
    # cnt2: rows 0, 1 the two paths' counts, [2, 0] the number of command events
    if new_sched:
        seed = seeds[lane]
        packet_arrivals(seed, sc_stream, K, m, h, sc_thr, sc_q, sc_tr, keys)
        receiver_events(keys, K, n_ticks, sc_tso, sc_ex, sc_t, sc_qi, cnt, order)
        for i in range(5):
            cnt2[0, i] = cnt[i]
        packet_arrivals(seed, ca_stream, K, m, h, ca_thr, ca_q, ca_tr, keys)
        cnt2[2, 0] = receiver_events(keys, K, n_ticks, ca_tso, ca_ex, ca_t, ca_qi, cnt, order)
        for i in range(5):
            cnt2[1, i] = cnt[i]
        _instants(m, K, d, sc_t, sc_qi, ca_t, ca_qi, cnt2[2, 0], sched, ovt)
    n_ca = cnt2[2, 0]
    for i in range(5):
        counts[lane, 0, i] = cnt2[0, i]
        counts[lane, 1, i] = cnt2[1, i]

    # ---- this lane's controller, in contiguous locals ----
    ci = cidx[lane]  # this lane's controller (lanes with the same gains share one)
    dd = Dd[ci]
    modal_c = c_modal[ci]
    for i in range(nc):
        cdg[i] = Ad[ci, i, i]
        csub[i] = Ad[ci, i, i - 1] if i > 0 else 0.0
        cb[i] = Bd[ci, i]
        cc[i] = Cd[ci, i]

    # ---- the loop, period by period ----
    x[:] = 0.0
    xc[:] = 0.0
    a_itae[:] = 0.0
    if full:
        a_iae[:] = 0.0
        a_ise[:] = 0.0
        a_itse[:] = 0.0
        a_istes[:] = 0.0
    ysx[0] = 0.0    # ysx[k + 1] = y[k]; ysx[0] = 0 is "no measurement yet"
    ua = 0.0        # actuator value as the plant sees it (delayed by d)
    dist_on = 0.0   # load disturbance at the plant input (delayed by d)
    k_dist = (dist_tick + d) // m if dist_tick >= 0 else np.int64(-1)
    o_dist = dist_tick + d - k_dist * m
    if 0 <= k_dist < K:
        sched[k_dist, 3] = 1  # the period where the disturbance starts takes the rare path
    p_ov = 0
    s_isco = 0.0
    s_itae_lin = 0.0  # ITAE of the periods integrated in closed form (in units of h)
    mm1 = 0.5 * m * (m - 1)
    t_div = -1.0
    # one or two modal states with equilibria, a modal controller, J only: the small loop
    if (nx == 1 or nx == 2) and p_modal and Mres == 0.0 and modal_c and not full:
        t_div, ua, dist_on, x0, x1, s_isco, s_itae_lin = _periods_small(
            K, m, h, Ts, r, y_bound, Dp, nx == 2, sp, W0ab, W1ab, CYab, CYoff, CP, offtab,
            sched, ovt, ysx, uc, a_itae, idx, yb, dd, nc, cdg, csub, cb, cc, xc,
            k_dist, o_dist, dist_size)
        x[0] = x0
        if nx == 2:
            x[1] = x1
        K_loop = 0
    else:
        K_loop = K
    # the general loop: any plant and controller, all metrics
    for k in range(K_loop):
        vp = ua + dist_on
        # 1. sensor sample (with D: the input held just before this instant)
        y = Dp * vp
        for i in range(nx):
            y += Cp[i] * x[i]
        if abs(y) > y_bound or not np.isfinite(y):
            t_div = k * Ts
            break
        ysx[k + 1] = y
        # 2. controller on the newest held measurement
        e = r - ysx[sched[k, 0]]
        u = dd * e
        for i in range(nc):
            u += cc[i] * xc[i]
        if modal_c:  # lower bidiagonal: update from the last state down
            for i in range(nc - 1, 0, -1):
                xc[i] = cdg[i] * xc[i] + csub[i] * xc[i - 1] + cb[i] * e
            if nc > 0:
                xc[0] = cdg[0] * xc[0] + cb[0] * e
        else:
            for i in range(nc):
                acc = cb[i] * e
                for q in range(nc):
                    acc += Ad[ci, i, q] * xc[q]
                xcn[i] = acc
            for i in range(nc):
                xc[i] = xcn[i]
        uc[k] = u
        s_isco += u * u
        # 3. the first command to land in this period (or none: a step of 0 at offset m)
        off = sched[k, 1]
        q = sched[k, 2]
        u_new = uc[max(q, 0)]
        u_new = u_new if q >= 0 else ua
        dv = u_new - ua
        ua = u_new
        tf0 = np.float64(k * m)
        # 4. end state: free response, held input, the first step (written out, not called: a
        #    call here would cost reference counting on every period)
        if p_modal:
            for j in range(nx):
                xn[j] = Pm[j, j] * x[j] + Sab_m[j] * vp + Send[off, j] * dv
        else:
            for j in range(nx):
                acc = Sab_m[j] * vp + Send[off, j] * dv
                for j2 in range(nx):
                    acc += Pm[j, j2] * x[j2]
                xn[j] = acc
        # 5. cost of the period's ticks
        extra = sched[k, 3] != 0
        if extra or full:
            # every tick's output (superposition of the period's steps), then its cost
            for i in range(m):
                yi = CYab[i] * vp + CYoff[off, i] * dv
                for j in range(nx):
                    yi += CP[i, j] * x[j]
                yb[i] = yi
            while ovt[p_ov, 0] == k:  # rare: more commands land in this period
                u_new = uc[ovt[p_ov, 2]]
                _add_step(nx, m, CYoff, Send, yb, xn, ovt[p_ov, 1], u_new - ua)
                ua = u_new
                p_ov += 1
            if k == k_dist:  # the load disturbance starts in this period
                _add_step(nx, m, CYoff, Send, yb, xn, o_dist, dist_size)
                dist_on = dist_size
            for i in range(m):
                ee = r - yb[i]
                ae = abs(ee)
                tt = (tf0 + idx[i]) * h
                a_itae[i] += tt * ae
                if full:
                    e2 = ee * ee
                    a_iae[i] += ae
                    a_ise[i] += e2
                    a_itse[i] += tt * e2
                    a_istes[i] += tt * tt * e2
        else:
            # J only: if the error cannot change sign inside the period (its distance from zero
            # at the first tick exceeds how far the output can move), its time-weighted absolute
            # integral is the signed one, a linear function of the period's inputs (no tick loop)
            y0 = CYab[0] * vp + CYoff[off, 0] * dv
            bound = Mres * abs(vp) + Moff[off] * abs(dv)
            s0 = W0ab * vp + W0off[off] * dv
            s1 = W1ab * vp + W1off[off] * dv
            for j in range(nx):
                xj = x[j]
                y0 += CP[0, j] * xj
                bound += MP[j] * abs(xj - Xeq[j] * vp)
                s0 += W0P[j] * xj
                s1 += W1P[j] * xj
            e0 = r - y0
            if abs(e0) > SAFE * bound:
                sig = r * (m * tf0 + mm1) - (tf0 * s0 + s1)
                s_itae_lin += sig if e0 > 0.0 else -sig
            else:
                for i in range(m):
                    yi = CYab[i] * vp + CYoff[off, i] * dv
                    for j in range(nx):
                        yi += CP[i, j] * x[j]
                    a_itae[i] += ((tf0 + idx[i]) * h) * abs(r - yi)
        for j in range(nx):
            x[j] = xn[j]
    alive = t_div < 0.0

    # ---- close the integrals, score, record ----
    TN = n_ticks * h
    if alive:
        y = Dp * (ua + dist_on)
        for i in range(nx):
            y += Cp[i] * x[i]
        ysx[K + 1] = y
        eN = r - y
        e0 = r - ysx[1]
        s_itae = s_itae_lin * h
        for i in range(m):
            s_itae += a_itae[i]
        itae = h * (s_itae + 0.5 * TN * abs(eN))
        if isco_applied:
            isco = 0.0
            for i in range(n_ca):
                t1 = ca_t[i + 1] if i + 1 < n_ca else n_ticks
                uq = uc[ca_qi[i]]
                isco += uq * uq * (t1 - ca_t[i])
            isco *= h
        else:
            isco = s_isco * Ts
        metrics[lane, 0] = w1 * itae + w2 * isco
        metrics[lane, 1] = itae
        metrics[lane, 2] = isco
        if full:
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            s4 = 0.0
            for i in range(m):
                s1 += a_iae[i]
                s2 += a_ise[i]
                s3 += a_itse[i]
                s4 += a_istes[i]
            metrics[lane, 3] = h * (s1 + 0.5 * (abs(eN) - abs(e0)))
            metrics[lane, 4] = h * (s2 + 0.5 * (eN * eN - e0 * e0))
            metrics[lane, 5] = h * (s3 + 0.5 * TN * eN * eN)
            metrics[lane, 6] = h * (s4 + 0.5 * TN * TN * eN * eN)
        else:
            for i in range(3, 7):
                metrics[lane, i] = np.nan
        metrics[lane, 7] = -1.0
    else:
        metrics[lane, 0] = penalty * (2.0 - t_div / T)
        for i in range(1, 7):
            metrics[lane, i] = np.nan
        metrics[lane, 7] = t_div
    if rec:
        k_end = K if alive else int(round(t_div / Ts))
        p = 0
        uav = 0.0
        for k in range(K):
            ok = k < k_end
            if ok:
                while ca_t[p] <= k * m:
                    uav = uc[ca_qi[p]]
                    p += 1
            rec_y[lane, k] = ysx[k + 1] if ok else np.nan
            rec_u[lane, k] = uc[k] if ok else np.nan
            rec_ua[lane, k] = uav if ok else np.nan
        rec_y[lane, K] = ysx[K + 1] if alive else np.nan


@njit(cache=True, parallel=True)
def run_lanes(seeds, by_seed,
              Pm, CP, CYab, CYoff, Sab_m, Send, Cp, Dp, d, p_modal,
              W0P, W1P, MP, W0ab, W1ab, Mres, W0off, W1off, Moff, Xeq,
              Ad, Bd, Cd, Dd, c_modal, cidx,
              m, K, h, Ts,
              sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex,
              ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex,
              r, dist_size, dist_tick,
              w1, w2, isco_applied, y_bound, penalty, full,
              metrics, counts, rec, rec_y, rec_u, rec_ua):
    """Run every lane; see the module docstring. Outputs are written in place.

    ``by_seed`` lists the lanes sorted by seed: consecutive lanes with the same seed (a tuning
    batch's candidates on common random numbers) share one drawn schedule.
    """
    L = seeds.shape[0]
    nx = Pm.shape[0]
    nc = Ad.shape[1]
    # the plant's per-offset and per-state constants of the small loop, packed once (read only)
    offtab = np.zeros((m + 1, 6))
    for o in range(m + 1):
        offtab[o, 0] = CYoff[o, 0]
        offtab[o, 1] = Moff[o]
        offtab[o, 2] = W0off[o]
        offtab[o, 3] = W1off[o]
        for j in range(min(nx, 2)):
            offtab[o, 4 + j] = Send[o, j]
    sp = np.zeros((2, 8))
    for j in range(min(nx, 2)):
        sp[j, 0] = Cp[j]
        sp[j, 1] = CP[0, j]
        sp[j, 2] = MP[j]
        sp[j, 3] = Xeq[j]
        sp[j, 4] = W0P[j]
        sp[j, 5] = W1P[j]
        sp[j, 6] = Pm[j, j]
        sp[j, 7] = Sab_m[j]
    n_chunks = (L + CHUNK - 1) // CHUNK
    for c in prange(n_chunks):
        keys = np.empty(K, np.int64)
        order = np.empty(K, np.int64)
        cnt = np.zeros(5, np.int64)
        cnt2 = np.zeros((3, 5), np.int64)
        sc_t = np.empty(K + 1, np.int64)
        sc_qi = np.empty(K + 1, np.int64)
        ca_t = np.empty(K + 1, np.int64)
        ca_qi = np.empty(K + 1, np.int64)
        sched = np.empty((K, 4), np.int64)
        ovt = np.empty((K + 1, 3), np.int64)
        ysx = np.zeros(K + 2)
        uc = np.zeros(K)
        x = np.zeros(nx)
        xn = np.zeros(nx)
        yb = np.zeros(m)
        xc = np.zeros(nc)
        xcn = np.zeros(nc)
        cdg = np.zeros(nc)
        csub = np.zeros(nc)
        cb = np.zeros(nc)
        cc = np.zeros(nc)
        idx = np.arange(m).astype(np.float64)
        a_itae = np.zeros(m)
        a_iae = np.zeros(m)
        a_ise = np.zeros(m)
        a_itse = np.zeros(m)
        a_istes = np.zeros(m)
        for pos in range(c * CHUNK, min(L, (c + 1) * CHUNK)):
            lane = by_seed[pos]
            new_sched = pos == c * CHUNK or seeds[lane] != seeds[by_seed[pos - 1]]
            _run_lane(lane, new_sched, seeds, Pm, CP, CYab, CYoff, Sab_m, Send, Cp, Dp, d, p_modal,
                      W0P, W1P, MP, W0ab, W1ab, Mres, W0off, W1off, Moff, Xeq,
                      Ad, Bd, Cd, Dd, c_modal, cidx, m, K, h, Ts,
                      sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex,
                      ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex,
                      r, dist_size, dist_tick, w1, w2, isco_applied, y_bound, penalty, full,
                      metrics, counts, rec, rec_y, rec_u, rec_ua,
                      keys, order, cnt, cnt2, sc_t, sc_qi, ca_t, ca_qi, sched, ovt, offtab, sp,
                      ysx, uc, x, xn, yb, xc, xcn, cdg, csub, cb, cc, idx,
                      a_itae, a_iae, a_ise, a_itse, a_istes)
