/* The general path of the engine's C kernel: any batch ncs_engine.simulate accepts, one lane at a time.
 *
 * Per lane the network's timing is drawn first (it does not depend on signal values): each path's
 * packet fates (draw_keys, ncs_kernel.h), the receiver's hold changes (receiver_events: TSO buffer
 * or not), and from them what each sampling period needs (instants: the measurement the
 * controller holds, the first command to reach the plant in the period and its tick offset, the
 * further ones in a list), so the loop does not search. Then the lane is stepped period by
 * period: sensor sample, controller, the input steps that land in the period, the plant's end
 * state from the period responses (one update per period instead of m dependent ticks) and the
 * cost of the period's ticks.
 *
 * The cost: with all metrics, or when more than one input step lands in the period, the output
 * of every tick is formed and its cost added (one partial sum per tick position). For J alone, a
 * period whose error cannot change sign (its distance from zero at the first tick exceeds a bound
 * on how far the output can move in the period) has a time-weighted absolute error that is the
 * signed one, a linear function of the period's inputs with precomputed weights; the ticks are
 * then not formed at all. It differs from the tick-by-tick sum by rounding only.
 *
 * Where a lane fits the common case (one or two modal plant states whose modes have equilibria, a
 * modal controller, J only), the controller's output is summed as the lock-step path sums it
 * (lockstep.c: at most two states, or up to twelve diagonal states as a fixed tree), so that the
 * two paths give the same numbers bit for bit.
 *
 * The actuator limit (umax finite) and its anti-windup run here only (the lock-step path does
 * not take such a batch): u = sat(v) of the controller's output v, and with the clamp the whole
 * controller state is held while u != v and e v > 0 (ncs_controller.ControllerBank, the one
 * Python definition). With all metrics the response metrics are formed from the ticks' outputs
 * as ncs_engine.cost.CostAccumulator forms them: overshoot, settling time, peak |u|.
 *
 * Lanes never mix: lane i's arithmetic is the same whatever call or thread it runs in. A lane
 * that diverges (R1: |y_k| past divergence_bound, or |u_k| past control_bound, at instant k)
 * stops there (its cost is the divergence penalty).
 */
#include "ncs_kernel.h"

#define NZ_TREE 12

/* receiver_events (channel.py): the receiver's hold changes ev_tick/ev_q (sorted by tick, at most
 * one per tick, ended by BIG / -1) and the path's counts; returns the number of events. keys: -1 lost. */
static i64 receiver_events(const i64 *keys, i64 n, i64 n_ticks, int tso, int exclusive, i64 *ev_tick, i64 *ev_q,
                           i64 *counts, i64 *order)
{
    i64 n_drop = 0, n_late = 0, n_disc = 0, ne = 0;
    if (tso) {
        const i64 bias = exclusive ? KEY_ONE : KEY_ONE - 1;
        const i64 late_key = (n_ticks << KEY_BITS) - bias;
        i64 min_key = late_key - 1, min_tick = n_ticks, n_acc = 0;
        for (i64 q = n - 1; q >= 0; q--) {
            const i64 kr = keys[q];
            const int lost = kr < 0;
            const i64 kq = lost ? BIG : kr;
            const i64 t = (kq + bias) >> KEY_BITS;
            n_drop += lost;
            n_late += (kq >= late_key) & !lost;
            n_acc += kq <= min_key;
            min_key = kq < min_key ? kq : min_key;
            order[ne] = q;
            ne += t < min_tick;
            min_tick = t < min_tick ? t : min_tick;
        }
        n_disc = n - n_drop - n_late - n_acc;
        for (i64 i = 0; i < ne; i++) { /* newest first -> oldest first */
            const i64 q = order[ne - 1 - i];
            ev_tick[i] = (keys[q] + bias) >> KEY_BITS;
            ev_q[i] = q;
        }
    } else {
        i64 na = 0;
        for (i64 q = 0; q < n; q++) {
            const i64 kq = keys[q];
            if (kq < 0) {
                n_drop++;
                continue;
            }
            const i64 t = exclusive ? (kq >> KEY_BITS) + 1 : (kq + (KEY_ONE - 1)) >> KEY_BITS;
            if (t >= n_ticks) {
                n_late++;
                continue;
            }
            i64 i = na; /* insertion by arrival time, older first on ties */
            while (i > 0 && keys[order[i - 1]] > kq) {
                order[i] = order[i - 1];
                i--;
            }
            order[i] = q;
            na++;
        }
        for (i64 i = 0; i < na; i++) {
            const i64 q = order[i];
            const i64 kq = keys[q];
            const i64 t = exclusive ? (kq >> KEY_BITS) + 1 : (kq + (KEY_ONE - 1)) >> KEY_BITS;
            if (ne > 0 && ev_tick[ne - 1] == t) {
                ev_q[ne - 1] = q;
            } else {
                ev_tick[ne] = t;
                ev_q[ne] = q;
                ne++;
            }
        }
    }
    counts[0] = n;
    counts[1] = n_drop;
    counts[2] = n_disc;
    counts[3] = n - n_drop - n_disc - n_late;
    counts[4] = n_late;
    ev_tick[ne] = BIG;
    ev_q[ne] = -1;
    return ne;
}

/* One lane's schedule: what each sampling period needs. */
typedef struct {
    i64 *held;       /* 1 + stamp of the measurement held at instant k (0: none yet) */
    i64 *first_off;  /* tick offset of the first command landing in period k (m: none) */
    i64 *first_q;    /* its stamp (-1: none) */
    i64 *rare;       /* 1: more commands land in period k (or the disturbance starts in it) */
    i64 *extra;      /* (k, offset, stamp) of the further commands, in order, ended by k = BIG */
    i64 *sc_tick, *sc_q, *ca_tick, *ca_q; /* the receivers' events */
    i64 n_ca;
    i64 counts[2][N_COUNTS];
} Schedule;

/* a / m for 0 <= a < 2**50 without a division instruction: the product with 1 / m is within one
 * of the quotient, and two comparisons correct it */
static inline i64 div_m(i64 a, i64 m, double inv_m)
{
    i64 q = (i64)((double)a * inv_m);
    q = (q + 1) * m <= a ? q + 1 : q;
    return q * m > a ? q - 1 : q;
}

/* instants: the receivers' events turned into the schedule rows, without searching */
static void instants(i64 m, i64 K, i64 d, Schedule *S)
{
    const double inv_m = 1.0 / (double)m;
    for (i64 k = 0; k < K; k++) {
        S->held[k] = -1;
        S->first_off[k] = m;
        S->first_q[k] = -1;
        S->rare[k] = 0;
    }
    for (i64 i = 0; S->sc_tick[i] < BIG; i++) {
        const i64 kk = div_m(S->sc_tick[i] + m - 1, m, inv_m); /* first instant at or after the arrival tick */
        if (kk < K)
            S->held[kk] = S->sc_q[i] + 1; /* in tick order: the last one of an instant wins */
    }
    i64 prev = 0;
    for (i64 k = 0; k < K; k++) {
        prev = S->held[k] >= 0 ? S->held[k] : prev;
        S->held[k] = prev;
    }
    i64 n_ex = 0, prev_k = -1;
    for (i64 i = 0; i < S->n_ca; i++) {
        const i64 tp = S->ca_tick[i] + d, kp = div_m(tp, m, inv_m);
        if (kp >= K)
            break;
        const i64 off = tp - kp * m;
        if (kp != prev_k) {
            S->first_off[kp] = off;
            S->first_q[kp] = S->ca_q[i];
            prev_k = kp;
        } else {
            S->extra[3 * n_ex] = kp;
            S->extra[3 * n_ex + 1] = off;
            S->extra[3 * n_ex + 2] = S->ca_q[i];
            S->rare[kp] = 1;
            n_ex++;
        }
    }
    S->extra[3 * n_ex] = BIG;
}

static void draw_schedule(const NcsInputs *in, i64 seed, i64 *keys, i64 *order, Schedule *S)
{
    const i64 m = in->ticks_per_period, K = in->n_periods, n_ticks = K * m;
    const NcsPath *sc = &in->sensor_path, *ca = &in->actuator_path;
    draw_keys(seed, sc, K, m, in->tick, keys, 1, -1);
    receiver_events(keys, K, n_ticks, (int)sc->tso, (int)sc->exclusive, S->sc_tick, S->sc_q, S->counts[0], order);
    draw_keys(seed, ca, K, m, in->tick, keys, 1, -1);
    S->n_ca = receiver_events(keys, K, n_ticks, (int)ca->tso, (int)ca->exclusive, S->ca_tick, S->ca_q, S->counts[1],
                              order);
    instants(m, K, in->input_delay_ticks, S);
}

/* work buffers of one call */
typedef struct {
    i64 *keys, *order;
    double *y_sample, *u_cmd, *x, *x_end, *y_tick, *ctl_x, *ctl_x_next, *tick_index;
    double *ctl_diag, *ctl_sub, *ctl_in, *ctl_out;
    double *a_itae, *a_iae, *a_ise, *a_itse, *a_istes;
} Work;

/* a step dv of the plant input at tick offset off, added to the period's outputs and end state */
static inline void add_step(const NcsInputs *in, double *y_tick, double *x_end, i64 off, double dv)
{
    const i64 m = in->ticks_per_period, nx = in->n_states;
    const double *step_out = in->tick_output_of_step + off * m, *step_end = in->end_state_of_step + off * nx;
    for (i64 i = off; i < m; i++)
        y_tick[i] += step_out[i] * dv;
    for (i64 j = 0; j < nx; j++)
        x_end[j] += step_end[j] * dv;
}

/* one lane through every sampling period; NX > 0: the plant has NX states (a constant, so that
 * the loops over the states unroll and the state stays in registers), 0: any */
static inline __attribute__((always_inline)) void lane_body(const NcsInputs *in, i64 lane, i64 ci, const Schedule *S,
                                                            Work *W, NcsOutputs *out, const i64 NX)
{
    const i64 nx = NX > 0 ? NX : in->n_states, nc = in->controller_states, m = in->ticks_per_period, K = in->n_periods;
    const i64 n_ticks = K * m, d = in->input_delay_ticks;
    const double h = in->tick, Ts = in->period, T = (double)K * Ts, r = in->setpoint;
    const double feed = in->feedthrough, motion_of_held = in->motion_of_held, y_bound = in->divergence_bound;
    const double *out_w = in->output_weights, *trans = in->period_transition;
    const double *tick_of_state = in->tick_output_of_state, *tick_of_held = in->tick_output_of_held;
    const double *tick_of_step = in->tick_output_of_step;
    const double *end_of_held = in->end_state_of_held, *end_of_step = in->end_state_of_step;
    const double *sum_of_state = in->tick_sum_of_state, *moment_of_state = in->tick_moment_of_state;
    const double *sum_of_step = in->tick_sum_of_step, *moment_of_step = in->tick_moment_of_step;
    const double *motion_of_step = in->motion_of_step, *motion_of_state = in->motion_of_state;
    const double *equil = in->equilibrium;
    const double sum_of_held = in->tick_sum_of_held, moment_of_held = in->tick_moment_of_held;
    const int full = (int)in->all_metrics, p_modal = (int)in->modal_plant;
    /* R1's bound on the command; the actuator limit (SAT) and the anti-windup (AW) */
    const double u_bound = in->control_bound, umax = in->umax;
    const int limited = umax < INFINITY, clamp = limited && in->anti_windup == 1;
    /* the response metrics (all metrics only): max sgn(r) y_i, the last tick outside the band
     * (found in a period whose largest |e| is outside it) */
    const double r_abs = fabs(r), r_sgn = r > 0.0 ? 1.0 : (r < 0.0 ? -1.0 : 0.0);
    const double band_abs = in->settling_band * r_abs;
    double y_peak = -INFINITY;
    i64 last_out = -1;
    double x_local[2], x_end_local[2];
    double *restrict x = NX > 0 ? x_local : W->x, *restrict x_end = NX > 0 ? x_end_local : W->x_end;
    double *restrict y_sample = W->y_sample, *restrict u_cmd = W->u_cmd, *restrict y_tick = W->y_tick;
    double *ctl_x = W->ctl_x, *ctl_x_next = W->ctl_x_next, *tick_index = W->tick_index;
    double *ctl_diag = W->ctl_diag, *ctl_sub = W->ctl_sub, *ctl_in = W->ctl_in, *ctl_out = W->ctl_out;
    double *a_itae = W->a_itae, *a_iae = W->a_iae, *a_ise = W->a_ise, *a_itse = W->a_itse, *a_istes = W->a_istes;

    for (int p = 0; p < 2; p++)
        for (int i = 0; i < N_COUNTS; i++)
            out->counts[(lane * 2 + p) * N_COUNTS + i] = S->counts[p][i];

    /* this lane's controller */
    const double *A = in->controller_A + ci * nc * nc;
    const double ctl_d = in->controller_D[ci];
    const int modal_c = (int)in->controller_modal[ci];
    for (i64 i = 0; i < nc; i++) {
        ctl_diag[i] = A[i * nc + i];
        ctl_sub[i] = i > 0 ? A[i * nc + i - 1] : 0.0;
        ctl_in[i] = in->controller_B[ci * nc + i];
        ctl_out[i] = in->controller_C[ci * nc + i];
    }
    /* the common case sums the controller's output as the lock-step path does (not under an
     * actuator limit, which the lock-step path does not take: there the controller loop below
     * runs with J alone and with all metrics alike, so the two give the same commands) */
    const int common = (nx == 1 || nx == 2) && p_modal && motion_of_held == 0.0 && modal_c && !full && !limited;
    int diag_c = 1;
    for (i64 i = 0; i < nc; i++)
        diag_c = diag_c && ctl_sub[i] == 0.0;
    const int two_state = common && nc <= 2;
    const int tree = common && nc > 2 && diag_c && nc <= NZ_TREE;
    double tree_a[NZ_TREE], tree_b[NZ_TREE], tree_c[NZ_TREE], tree_x[NZ_TREE];
    for (int i = 0; i < NZ_TREE; i++) {
        tree_a[i] = i < nc ? ctl_diag[i] : 0.0;
        tree_b[i] = i < nc ? ctl_in[i] : 0.0;
        tree_c[i] = i < nc ? ctl_out[i] : 0.0;
        tree_x[i] = 0.0;
    }
    const double a_first = tree_a[0], b_first = tree_b[0], c_first = tree_c[0];
    const double a_second = nc > 1 ? ctl_diag[1] : 0.0, a_second_first = nc > 1 ? ctl_sub[1] : 0.0;
    const double b_second = nc > 1 ? ctl_in[1] : 0.0, c_second = nc > 1 ? ctl_out[1] : 0.0;
    double x_first = 0.0, x_second = 0.0;

    for (i64 j = 0; j < nx; j++)
        x[j] = 0.0;
    for (i64 i = 0; i < nc; i++)
        ctl_x[i] = 0.0;
    for (i64 i = 0; i < m; i++) {
        a_itae[i] = 0.0;
        if (full)
            a_iae[i] = a_ise[i] = a_itse[i] = a_istes[i] = 0.0;
    }
    y_sample[0] = 0.0;   /* y_sample[k + 1] = y[k]; y_sample[0] = 0 is "no measurement yet" */
    double ua = 0.0;      /* actuator value as the plant sees it (delayed by d) */
    double dist_on = 0.0; /* load disturbance at the plant input (delayed by d) */
    const i64 k_dist = in->disturbance_tick >= 0 ? (in->disturbance_tick + d) / m : -1;
    const i64 o_dist = in->disturbance_tick + d - k_dist * m;
    i64 next_extra = 0;
    double s_isco = 0.0, s_itae_lin = 0.0; /* the closed-form periods' ITAE, in units of h */
    const double mm1 = 0.5 * (double)m * (double)(m - 1);
    double t_div = -1.0;
    for (i64 k = 0; k < K; k++) {
        const double vp = ua + dist_on;
        /* 1. sensor sample (with D: the input held just before this instant) */
        double y = feed * vp;
        for (i64 i = 0; i < nx; i++)
            y += out_w[i] * x[i];
        if (fabs(y) > y_bound || !isfinite(y)) {
            t_div = (double)k * Ts;
            break;
        }
        y_sample[k + 1] = y;
        /* 2. controller on the newest held measurement */
        const double e = r - y_sample[S->held[k]];
        double u;
        if (two_state) {
            u = ctl_d * e + c_first * x_first + c_second * x_second;
            x_second = a_second * x_second + a_second_first * x_first + b_second * e;
            x_first = a_first * x_first + b_first * e;
        } else if (tree) {
            const double *c = tree_c, *z = tree_x;
            u = ctl_d * e + (((c[0] * z[0] + c[1] * z[1]) + (c[2] * z[2] + c[3] * z[3]))
                             + ((c[4] * z[4] + c[5] * z[5]) + (c[6] * z[6] + c[7] * z[7]))
                             + ((c[8] * z[8] + c[9] * z[9]) + (c[10] * z[10] + c[11] * z[11])));
            for (int i = 0; i < NZ_TREE; i++)
                tree_x[i] = tree_a[i] * tree_x[i] + tree_b[i] * e;
        } else {
            /* v: the controller's output; u = sat(v) (SAT); AW "clamp": the whole state held while
             * the command is saturated and the error drives it further (u != v, e v > 0) */
            double v = ctl_d * e;
            for (i64 i = 0; i < nc; i++)
                v += ctl_out[i] * ctl_x[i];
            u = limited ? (v > umax ? umax : (v < -umax ? -umax : v)) : v;
            const int hold = clamp && u != v && e * v > 0.0;
            if (hold) {
                /* x[k + 1] = x[k] */
            } else if (modal_c) { /* lower bidiagonal: update from the last state down */
                for (i64 i = nc - 1; i > 0; i--)
                    ctl_x[i] = ctl_diag[i] * ctl_x[i] + ctl_sub[i] * ctl_x[i - 1] + ctl_in[i] * e;
                if (nc > 0)
                    ctl_x[0] = ctl_diag[0] * ctl_x[0] + ctl_in[0] * e;
            } else {
                for (i64 i = 0; i < nc; i++) {
                    double acc = ctl_in[i] * e;
                    for (i64 q = 0; q < nc; q++)
                        acc += A[i * nc + q] * ctl_x[q];
                    ctl_x_next[i] = acc;
                }
                for (i64 i = 0; i < nc; i++)
                    ctl_x[i] = ctl_x_next[i];
            }
        }
        /* R1 on the command (after SAT): the lane stops here, u not counted */
        if (!(fabs(u) <= u_bound)) {
            t_div = (double)k * Ts;
            break;
        }
        u_cmd[k] = u;
        s_isco += u * u;
        /* 3. the first command to land in this period (or none: a step of 0 at offset m) */
        const i64 off = S->first_off[k], q = S->first_q[k];
        const double u_new = q >= 0 ? u_cmd[q] : ua;
        const double dv = u_new - ua;
        ua = u_new;
        const double tf0 = (double)(k * m);
        /* 4. end state: free response, held input, the first step */
        const double *step_end = end_of_step + off * nx;
        if (p_modal) {
            for (i64 j = 0; j < nx; j++)
                x_end[j] = trans[j * nx + j] * x[j] + end_of_held[j] * vp + step_end[j] * dv;
        } else {
            for (i64 j = 0; j < nx; j++) {
                double acc = end_of_held[j] * vp + step_end[j] * dv;
                for (i64 j2 = 0; j2 < nx; j2++)
                    acc += trans[j * nx + j2] * x[j2];
                x_end[j] = acc;
            }
        }
        /* 5. cost of the period's ticks */
        const double *step_out = tick_of_step + off * m;
        if (S->rare[k] || k == k_dist || full) {
            /* every tick's output (superposition of the period's steps), then its cost */
            for (i64 i = 0; i < m; i++) {
                double yi = tick_of_held[i] * vp + step_out[i] * dv;
                for (i64 j = 0; j < nx; j++)
                    yi += tick_of_state[i * nx + j] * x[j];
                y_tick[i] = yi;
            }
            while (S->extra[3 * next_extra] == k) { /* rare: more commands land in this period */
                const double u2 = u_cmd[S->extra[3 * next_extra + 2]];
                add_step(in, y_tick, x_end, S->extra[3 * next_extra + 1], u2 - ua);
                ua = u2;
                next_extra++;
            }
            if (k == k_dist) { /* the load disturbance starts in this period */
                add_step(in, y_tick, x_end, o_dist, in->disturbance_size);
                dist_on = in->disturbance_size;
            }
            if (full) { /* two loops: the one for J alone stays a vector loop */
                double ae_max = 0.0;
                for (i64 i = 0; i < m; i++) {
                    const double ee = r - y_tick[i], ae = fabs(ee), tt = (tf0 + tick_index[i]) * h;
                    const double e2 = ee * ee, sy = r_sgn * y_tick[i];
                    a_itae[i] += tt * ae;
                    a_iae[i] += ae;
                    a_ise[i] += e2;
                    a_itse[i] += tt * e2;
                    a_istes[i] += tt * tt * e2;
                    y_peak = sy > y_peak ? sy : y_peak;
                    ae_max = ae > ae_max ? ae : ae_max;
                }
                if (ae_max > band_abs) { /* outside the band in this period: its last tick outside */
                    i64 i = m - 1;
                    while (!(fabs(r - y_tick[i]) > band_abs))
                        i--;
                    last_out = k * m + i;
                }
            } else {
                for (i64 i = 0; i < m; i++) {
                    const double ae = fabs(r - y_tick[i]), tt = (tf0 + tick_index[i]) * h;
                    a_itae[i] += tt * ae;
                }
            }
        } else {
            /* J only: the closed form where the error cannot change sign in the period */
            double y0 = tick_of_held[0] * vp + step_out[0] * dv;
            double bound = motion_of_held * fabs(vp) + motion_of_step[off] * fabs(dv);
            double s0 = sum_of_held * vp + sum_of_step[off] * dv, s1 = moment_of_held * vp + moment_of_step[off] * dv;
            for (i64 j = 0; j < nx; j++) {
                const double xj = x[j];
                y0 += tick_of_state[j] * xj;
                bound += motion_of_state[j] * fabs(xj - equil[j] * vp);
                s0 += sum_of_state[j] * xj;
                s1 += moment_of_state[j] * xj;
            }
            const double e0 = r - y0;
            if (fabs(e0) > SAFE * bound) {
                const double sig = r * ((double)m * tf0 + mm1) - (tf0 * s0 + s1);
                s_itae_lin += e0 > 0.0 ? sig : -sig;
            } else {
                for (i64 i = 0; i < m; i++) {
                    double yi = tick_of_held[i] * vp + step_out[i] * dv;
                    for (i64 j = 0; j < nx; j++)
                        yi += tick_of_state[i * nx + j] * x[j];
                    a_itae[i] += ((tf0 + tick_index[i]) * h) * fabs(r - yi);
                }
            }
        }
        for (i64 j = 0; j < nx; j++)
            x[j] = x_end[j];
    }
    const int alive = t_div < 0.0;

    /* close the integrals, score, record */
    double *mt = out->metrics + lane * N_METRICS;
    const double TN = (double)n_ticks * h;
    if (alive) {
        double y = feed * (ua + dist_on);
        for (i64 i = 0; i < nx; i++)
            y += out_w[i] * x[i];
        y_sample[K + 1] = y;
        const double eN = r - y, e0 = r - y_sample[1];
        double s_itae = s_itae_lin * h;
        for (i64 i = 0; i < m; i++)
            s_itae += a_itae[i];
        const double itae = h * (s_itae + 0.5 * TN * fabs(eN));
        double isco;
        if (in->isco_of_applied) {
            isco = 0.0;
            for (i64 i = 0; i < S->n_ca; i++) {
                const i64 t1 = i + 1 < S->n_ca ? S->ca_tick[i + 1] : n_ticks;
                const double uq = u_cmd[S->ca_q[i]];
                isco += uq * uq * (double)(t1 - S->ca_tick[i]);
            }
            isco *= h;
        } else {
            isco = s_isco * Ts;
        }
        mt[0] = in->w_itae * itae + in->w_isco * isco;
        mt[1] = itae;
        mt[2] = isco;
        if (full) {
            double s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0;
            for (i64 i = 0; i < m; i++) {
                s1 += a_iae[i];
                s2 += a_ise[i];
                s3 += a_itse[i];
                s4 += a_istes[i];
            }
            mt[3] = h * (s1 + 0.5 * (fabs(eN) - fabs(e0)));
            mt[4] = h * (s2 + 0.5 * (eN * eN - e0 * e0));
            mt[5] = h * (s3 + 0.5 * TN * eN * eN);
            mt[6] = h * (s4 + 0.5 * TN * TN * eN * eN);
            /* the response over the ticks 0..N (y at tick N: the end output) */
            const double sy = r_sgn * y;
            y_peak = sy > y_peak ? sy : y_peak;
            last_out = fabs(eN) > band_abs ? n_ticks : last_out;
            const double ov = (y_peak - r_abs) / r_abs;
            mt[8] = r == 0.0 ? NAN : (ov > 0.0 ? ov : 0.0);
            const double settled = last_out < 0 ? 0.0 : (last_out < n_ticks ? (double)(last_out + 1) * h : INFINITY);
            mt[9] = r == 0.0 ? NAN : settled;
            double u_peak = 0.0; /* over the commands sent (after SAT) */
            for (i64 k = 0; k < K; k++) {
                const double au = fabs(u_cmd[k]);
                u_peak = au > u_peak ? au : u_peak;
            }
            mt[10] = u_peak;
        } else {
            for (int i = 3; i < 7; i++)
                mt[i] = NAN;
            for (int i = 8; i < N_METRICS; i++)
                mt[i] = NAN;
        }
        mt[7] = -1.0;
    } else {
        mt[0] = in->penalty * (2.0 - t_div / T);
        for (int i = 1; i < N_METRICS; i++)
            mt[i] = NAN;
        mt[7] = t_div;
    }
    if (in->record) {
        const i64 k_end = alive ? K : (i64)nearbyint(t_div / Ts);
        double *ry = out->y + lane * (K + 1), *ru = out->u + lane * K, *rua = out->u_applied + lane * K;
        i64 p = 0;
        double uav = 0.0;
        for (i64 k = 0; k < K; k++) {
            const int ok = k < k_end;
            if (ok) {
                while (S->ca_tick[p] <= k * m) {
                    uav = u_cmd[S->ca_q[p]];
                    p++;
                }
            }
            ry[k] = ok ? y_sample[k + 1] : NAN;
            ru[k] = ok ? u_cmd[k] : NAN;
            rua[k] = ok ? uav : NAN;
        }
        ry[K] = alive ? y_sample[K + 1] : NAN;
    }
}

static __attribute__((noinline)) void run_lane_1(const NcsInputs *in, i64 lane, i64 ci, const Schedule *S, Work *W,
                                                  NcsOutputs *out)
{
    lane_body(in, lane, ci, S, W, out, 1);
}

static __attribute__((noinline)) void run_lane_2(const NcsInputs *in, i64 lane, i64 ci, const Schedule *S, Work *W,
                                                  NcsOutputs *out)
{
    lane_body(in, lane, ci, S, W, out, 2);
}

static __attribute__((noinline)) void run_lane_n(const NcsInputs *in, i64 lane, i64 ci, const Schedule *S, Work *W,
                                                  NcsOutputs *out)
{
    lane_body(in, lane, ci, S, W, out, 0);
}

static void run_lane(const NcsInputs *in, i64 lane, i64 ci, const Schedule *S, Work *W, NcsOutputs *out)
{
    if (in->n_states == 1)
        run_lane_1(in, lane, ci, S, W, out);
    else if (in->n_states == 2)
        run_lane_2(in, lane, ci, S, W, out);
    else
        run_lane_n(in, lane, ci, S, W, out);
}

/* Run lanes[0 .. n_lanes-1] (sorted by seed: consecutive lanes with the same seed share one drawn
 * schedule); lane i's controller is controller_of_lane[i]. Returns 0, or -1 if memory ran out. */
int ncs_run_general(const NcsInputs *in, i64 n_lanes, const i64 *lanes, const i64 *seeds,
                    const i64 *controller_of_lane, NcsOutputs *out)
{
    const i64 K = in->n_periods, m = in->ticks_per_period, nx = in->n_states, nc = in->controller_states;
    const size_t n_int = 2 * (size_t)K + 4 * (size_t)K + 3 * (size_t)(K + 1) + 4 * (size_t)(K + 1);
    const size_t n_dbl = (size_t)(K + 2) + (size_t)K + 2 * (size_t)nx + (size_t)m + 6 * (size_t)nc + (size_t)m
                         + 5 * (size_t)m;
    i64 *ibuf = malloc(sizeof(i64) * (n_int + 1));
    double *dbuf = malloc(sizeof(double) * (n_dbl + 1));
    if (!ibuf || !dbuf) {
        free(ibuf);
        free(dbuf);
        return -1;
    }
    Work W;
    Schedule S;
    i64 *pi = ibuf;
    W.keys = pi; pi += K;
    W.order = pi; pi += K;
    S.held = pi; pi += K;
    S.first_off = pi; pi += K;
    S.first_q = pi; pi += K;
    S.rare = pi; pi += K;
    S.extra = pi; pi += 3 * (K + 1);
    S.sc_tick = pi; pi += K + 1;
    S.sc_q = pi; pi += K + 1;
    S.ca_tick = pi; pi += K + 1;
    S.ca_q = pi; pi += K + 1;
    double *pd = dbuf;
    W.y_sample = pd; pd += K + 2;
    W.u_cmd = pd; pd += K;
    W.x = pd; pd += nx;
    W.x_end = pd; pd += nx;
    W.y_tick = pd; pd += m;
    W.ctl_x = pd; pd += nc;
    W.ctl_x_next = pd; pd += nc;
    W.ctl_diag = pd; pd += nc;
    W.ctl_sub = pd; pd += nc;
    W.ctl_in = pd; pd += nc;
    W.ctl_out = pd; pd += nc;
    W.tick_index = pd; pd += m;
    W.a_itae = pd; pd += m;
    W.a_iae = pd; pd += m;
    W.a_ise = pd; pd += m;
    W.a_itse = pd; pd += m;
    W.a_istes = pd; pd += m;
    if ((size_t)(pi - ibuf) != n_int || (size_t)(pd - dbuf) != n_dbl)
        abort(); /* the layout above and the sizes disagree: a bug, not bad input */
    for (i64 i = 0; i < m; i++)
        W.tick_index[i] = (double)i;
    for (i64 pos = 0; pos < n_lanes; pos++) {
        const i64 lane = lanes[pos];
        if (pos == 0 || seeds[lane] != seeds[lanes[pos - 1]])
            draw_schedule(in, seeds[lane], W.keys, W.order, &S);
        run_lane(in, lane, controller_of_lane[lane], &S, &W, out);
    }
    free(ibuf);
    free(dbuf);
    return 0;
}

/* One lane's schedule of one path, as the general path draws it: the keys (-1 lost), the
 * receiver's events (ev_tick/ev_q, n + 1 each, ended by BIG / -1) and the counts; returns the
 * number of events. For tests/test_kernel.py, which compares it with ncs_netem.channel. */
i64 ncs_path_events(const NcsPath *p, i64 seed, i64 n, i64 m, double h, i64 n_ticks, i64 *keys, i64 *ev_tick,
                    i64 *ev_q, i64 *counts)
{
    i64 *order = malloc(sizeof(i64) * (size_t)(n > 0 ? n : 1));
    if (!order)
        return -1;
    draw_keys(seed, p, n, m, h, keys, 1, -1);
    const i64 ne = receiver_events(keys, n, n_ticks, (int)p->tso, (int)p->exclusive, ev_tick, ev_q, counts, order);
    free(order);
    return ne;
}
