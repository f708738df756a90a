/* Fused kernels of the classical renderer's cost phase (fadiv_cli.models.classic.cost).
 *
 * Each function does in one pass over a chunk of planes what the torch path does in several:
 * the pairs' matching statistics (`pair_errors`), the matching window's sums (`window_sums`: the
 * one exception to the order below, its sums added in another order than cv2's), the logits from
 * them (`cost_logits`), and the fold of a chunk's logits into the running sums
 * (`fold_chunk`'s mask and `PlaneSums.add`). The torch functions are the reference: these follow
 * their float operations in the same order, and differ only in exp (a polynomial here, within
 * 2 ulp of the true value) and in where a compiler may keep a value in a wider register (none on
 * x86-64). Maxima skip a NaN logit where torch's propagate it (NaN arises only from NaN inputs, or
 * from brightness_floor 0 on black pixels, where both paths' frames are undefined). Every function
 * releases the GIL, so the renderer's worker threads run them at once.
 *
 * Arguments are addresses (tensor.data_ptr()) and strides in floats; the Python side
 * (`fadiv_cli.models.classic.kernels`) checks dtypes, shapes and contiguity before calling.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 256 /* pixels of one block of the fold: its per-plane values stay in L1 */
#define MAX_CHUNK 16 /* planes of a fold (its stack frame: about 30 KiB) */
#define MAX_VIEWS 8

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__) && defined(__GLIBC__)
#define VECTOR_CLONES __attribute__((target_clones("avx2", "default"))) /* (needs ifunc: glibc) */
#else
#define VECTOR_CLONES
#endif
#ifdef _MSC_VER
#define restrict __restrict
#endif

static const float CUT = (float)(4.248354255291589e-18 * (1.0 - 1e-6)); /* just under float32 exp(-40) */

/* exp(x) for x in [-87, 88], within 2 ulp (Cody-Waite reduction, degree-6 polynomial); written
 * without branches so that loops over pixels vectorise. */
static inline float fexp(float x) {
    x = x >= -87.0f ? x : -87.0f; /* (NaN too: no undefined conversion below; exp_cut keeps NaN) */
    x = x <= 88.0f ? x : 88.0f;
#if defined(__FLT_EVAL_METHOD__) && __FLT_EVAL_METHOD__ != 0
    float n = rintf(x * 1.44269504088896341f); /* x87: the rounding trick needs float arithmetic */
#else
    const float magic = 12582912.0f; /* 1.5 * 2^23: rounds to the nearest integer */
    float n = (x * 1.44269504088896341f + magic) - magic;
#endif
    float r = x - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    union { int32_t i; float f; } s;
    s.i = ((int32_t)n + 127) << 23;
    return p * s.f;
}

/* exp_cut: exp of x clamped to >= -41, 0 at or below just under e^-40 (cost.exp_cut). */
static inline float exp_cut(float x) {
    float e = fexp(x < -41.0f ? -41.0f : x);
    return e > CUT ? e : (x != x ? x : 0.0f); /* NaN stays NaN, as torch's threshold keeps it */
}

/* --- pair statistics -------------------------------------------------------------------------- */

/* The colour channels c0-c2 and validity of one view's plane: x + c * sc. */
#define CH(x, c) ((x) + (c) * sc)

VECTOR_CLONES
static void pair_stats_2(const float *restrict a, const float *restrict b, Py_ssize_t sc, Py_ssize_t hw, float floor_,
                         int normalised, float *restrict err, float *restrict pairs, float *restrict g,
                         float *restrict g2) {
    const float sixth = (float)(1.0 / 6.0);
    const float *restrict a0 = CH(a, 0), *restrict a1 = CH(a, 1), *restrict a2 = CH(a, 2), *restrict a3 = CH(a, 3);
    const float *restrict b0 = CH(b, 0), *restrict b1 = CH(b, 1), *restrict b2 = CH(b, 2), *restrict b3 = CH(b, 3);
    for (Py_ssize_t i = 0; i < hw; i++) {
        float pr = a3[i] * b3[i];
        float e = (fabsf(a0[i] - b0[i]) + fabsf(a1[i] - b1[i])) + fabsf(a2[i] - b2[i]);
        float br = (((a0[i] + b0[i]) + (a1[i] + b1[i])) + (a2[i] + b2[i])) * sixth;
        e = normalised ? e / (br + floor_) : e;
        err[i] = e * pr;
        pairs[i] = pr;
        float gi = br * pr;
        g[i] = gi;
        g2[i] = gi * br;
    }
}

VECTOR_CLONES
static void pair_stats_add(const float *restrict a, const float *restrict b, Py_ssize_t sc, Py_ssize_t hw,
                           float floor_, int normalised, float *restrict err, float *restrict pairs,
                           float *restrict g, float *restrict g2) {
    const float sixth = (float)(1.0 / 6.0);
    const float *restrict a0 = CH(a, 0), *restrict a1 = CH(a, 1), *restrict a2 = CH(a, 2), *restrict a3 = CH(a, 3);
    const float *restrict b0 = CH(b, 0), *restrict b1 = CH(b, 1), *restrict b2 = CH(b, 2), *restrict b3 = CH(b, 3);
    for (Py_ssize_t i = 0; i < hw; i++) {
        float m = a3[i] * b3[i];
        float e = (fabsf(a0[i] - b0[i]) + fabsf(a1[i] - b1[i])) + fabsf(a2[i] - b2[i]);
        float br = (((a0[i] + b0[i]) + (a1[i] + b1[i])) + (a2[i] + b2[i])) * sixth;
        e = normalised ? e / (br + floor_) : e;
        pairs[i] += m;
        err[i] += e * m;
        g[i] += br * m;
        g2[i] += (br * br) * m;
    }
}

/* pair_stats(vol, V, n, hw, sv, sp, sc, floor, normalised, stats, ss): for each plane j < n the
 * sums over the pairs of views into stats (4 maps: error, pair validity, brightness, its square,
 * each ss floats apart; plane j at j * hw), of vol: view v, plane j, channel c at
 * v * sv + j * sp + c * sc (colour 0-2, validity 3), hw contiguous pixels. */
static PyObject *pair_stats(PyObject *self, PyObject *args) {
    unsigned long long vp, sp_;
    Py_ssize_t V, n, hw, sv, sp, sc, ss;
    float floor_;
    int normalised;
    if (!PyArg_ParseTuple(args, "KnnnnnnfpKn", &vp, &V, &n, &hw, &sv, &sp, &sc, &floor_, &normalised, &sp_, &ss))
        return NULL;
    const float *vol = (const float *)(uintptr_t)vp;
    float *st = (float *)(uintptr_t)sp_;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < n; j++) {
        float *err = st + j * hw, *pairs = err + ss, *g = err + 2 * ss, *g2 = err + 3 * ss;
        if (V == 2) {
            pair_stats_2(vol + j * sp, vol + sv + j * sp, sc, hw, floor_, normalised, err, pairs, g, g2);
        } else {
            for (int c = 0; c < 4; c++) memset(err + c * ss, 0, hw * sizeof(float));
            for (Py_ssize_t a = 0; a < V; a++)
                for (Py_ssize_t b = a + 1; b < V; b++)
                    pair_stats_add(vol + a * sv + j * sp, vol + b * sv + j * sp, sc, hw, floor_, normalised, err,
                                   pairs, g, g2);
        }
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* --- logits from the box sums ----------------------------------------------------------------- */

VECTOR_CLONES
static void logits_plane(const float *restrict num, const float *restrict den_, const float *restrict bg,
                         const float *restrict bg2, Py_ssize_t hw, float scale, int texture, float tex_scale,
                         float tex_weight, float thr, float *restrict out) {
    for (Py_ssize_t i = 0; i < hw; i++) {
        float den = den_[i] < 1e-6f ? 1e-6f : den_[i];
        float o = (num[i] / den) * scale;
        if (texture) {
            float mg = bg[i] / den;
            float var = bg2[i] / den + -(mg * mg);
            float t = var * tex_scale;
            t = t < -80.0f ? -80.0f : t;
            o = o + tex_weight * fexp(t);
        }
        out[i] = den < thr ? -1e4f : o;
    }
}

/* logits(boxed, ss, n, hw, scale, texture, tex_scale, tex_weight, thr, out): for each plane j < n
 * (boxed: the box sums of error, validity, brightness and its square, ss floats apart, plane j at
 * j * hw) out[j * hw + i] = num / den * scale (+ tex_weight * exp(max(var * tex_scale, -80)) with
 * texture, var the window's brightness variance), den clamped to >= 1e-6; -1e4 where den < thr. */
static PyObject *logits(PyObject *self, PyObject *args) {
    unsigned long long bp, op;
    Py_ssize_t ss, n, hw;
    float scale, tex_scale, tex_weight, thr;
    int texture;
    if (!PyArg_ParseTuple(args, "KnnnfpfffK", &bp, &ss, &n, &hw, &scale, &texture, &tex_scale, &tex_weight, &thr, &op))
        return NULL;
    const float *bx = (const float *)(uintptr_t)bp;
    float *out = (float *)(uintptr_t)op;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < n; j++) {
        const float *num = bx + j * hw;
        logits_plane(num, num + ss, num + 2 * ss, num + 3 * ss, hw, scale, texture, tex_scale, tex_weight, thr,
                     out + j * hw);
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* The view weights, a sequence of V floats, into w; -1 with an exception set. */
static int read_weights(PyObject *vw, Py_ssize_t V, float *w) {
    PyObject *seq = PySequence_Fast(vw, "view weights must be a sequence");
    if (!seq) return -1;
    if (PySequence_Fast_GET_SIZE(seq) != V) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "one view weight per view");
        return -1;
    }
    for (Py_ssize_t v = 0; v < V; v++) w[v] = (float)PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, v));
    Py_DECREF(seq);
    return PyErr_Occurred() ? -1 : 0;
}

/* --- the fold into the running sums ----------------------------------------------------------- */

typedef struct {
    float *lg; /* the logits; with clo, chi: less the soft prior's cost, in place */
    const float *vol;
    const int16_t *lo, *hi;   /* per-pixel plane bounds, or NULL */
    const int16_t *clo, *chi; /* the planes free of the soft cost within them, or NULL */
    float soft;               /* the cost per plane past clo, chi */
    Py_ssize_t n, hw, d0, V, sv, sp, sc;
    float vw[MAX_VIEWS];
    float *best, *ref, *sum, *cnt, *rgb; /* rgb: 3 maps, hw apart */
    int64_t *arg;
} Fold;

VECTOR_CLONES
static void fold_block(const Fold *f, Py_ssize_t i0, Py_ssize_t m) {
    float l[MAX_CHUNK][BLOCK], val[BLOCK], fac[BLOCK], s[BLOCK], cn[BLOCK], r0[BLOCK], r1[BLOCK], r2[BLOCK];
    float count[BLOCK], c0[BLOCK], c1[BLOCK], c2[BLOCK];
    int32_t idx[BLOCK];
    const Py_ssize_t n = f->n, hw = f->hw, sc = f->sc;
    for (Py_ssize_t j = 0; j < n; j++) { /* the logits, -inf where off (too little support, out of bounds) */
        float *restrict src = f->lg + j * hw + i0;
        float *restrict lj = l[j];
        const int dj = (int)(f->d0 + j);
        if (f->clo) { /* as cost.fold_chunk: less soft * (planes past the core) where supported, in place */
            const int16_t *restrict lo = f->lo + i0, *restrict hi = f->hi + i0;
            const int16_t *restrict clo = f->clo + i0, *restrict chi = f->chi + i0;
            const float soft = f->soft;
            for (Py_ssize_t i = 0; i < m; i++) {
                float v = src[i];
                int off = v <= -0.5e4f; /* the support test on the logit as it came */
                int below = clo[i] - dj, above = dj - chi[i];
                float past = (float)((below > 0 ? below : 0) + (above > 0 ? above : 0));
                v = off ? v : v - past * soft;
                src[i] = v;
                lj[i] = off | (dj < lo[i]) | (dj > hi[i]) ? -INFINITY : v;
            }
        } else if (f->lo) {
            const int16_t *restrict lo = f->lo + i0, *restrict hi = f->hi + i0;
            for (Py_ssize_t i = 0; i < m; i++)
                lj[i] = (src[i] <= -0.5e4f) | (dj < lo[i]) | (dj > hi[i]) ? -INFINITY : src[i];
        } else {
            for (Py_ssize_t i = 0; i < m; i++) lj[i] = src[i] <= -0.5e4f ? -INFINITY : src[i];
        }
    }
    for (Py_ssize_t i = 0; i < m; i++) { val[i] = l[0][i]; idx[i] = 0; }
    for (Py_ssize_t j = 1; j < n; j++) {
        const float *restrict lj = l[j];
        for (Py_ssize_t i = 0; i < m; i++) {
            int gt = lj[i] > val[i];
            val[i] = gt ? lj[i] : val[i];
            idx[i] = gt ? (int32_t)j : idx[i];
        }
    }
    float *restrict best = f->best + i0, *restrict ref = f->ref + i0;
    int64_t *restrict arg = f->arg + i0;
    for (Py_ssize_t i = 0; i < m; i++) { /* best planes */
        if (val[i] > best[i]) {
            best[i] = val[i];
            arg[i] = (int64_t)idx[i] + f->d0;
        }
    }
    for (Py_ssize_t i = 0; i < m; i++) { /* the sums' new reference and their factor */
        float nw = val[i] > ref[i] ? val[i] : ref[i];
        fac[i] = exp_cut(ref[i] - nw);
        ref[i] = nw;
    }
    for (Py_ssize_t i = 0; i < m; i++) s[i] = cn[i] = r0[i] = r1[i] = r2[i] = 0.0f;
    for (Py_ssize_t j = 0; j < n; j++) {
        const float *restrict p = f->vol + j * f->sp + i0;
        const float *restrict p0 = CH(p, 0), *restrict p1 = CH(p, 1), *restrict p2 = CH(p, 2), *restrict p3 = CH(p, 3);
        const float w0 = f->vw[0];
        for (Py_ssize_t i = 0; i < m; i++) { /* the views' weighted colours (as PlaneSums.add: view 0, then the rest) */
            float ct = p3[i] * w0;
            count[i] = ct;
            c0[i] = p0[i] * ct;
            c1[i] = p1[i] * ct;
            c2[i] = p2[i] * ct;
        }
        for (Py_ssize_t v = 1; v < f->V; v++) {
            const float *restrict q = p + v * f->sv;
            const float *restrict q0 = CH(q, 0), *restrict q1 = CH(q, 1), *restrict q2 = CH(q, 2);
            const float *restrict q3 = CH(q, 3);
            const float wv = f->vw[v];
            for (Py_ssize_t i = 0; i < m; i++) {
                float mv = q3[i] * wv;
                count[i] += mv;
                c0[i] += q0[i] * mv;
                c1[i] += q1[i] * mv;
                c2[i] += q2[i] * mv;
            }
        }
        const float *restrict lj = l[j];
        for (Py_ssize_t i = 0; i < m; i++) {
            float w = exp_cut(lj[i] - ref[i]);
            s[i] += w;
            cn[i] += count[i] * w;
            r0[i] += c0[i] * w;
            r1[i] += c1[i] * w;
            r2[i] += c2[i] * w;
        }
    }
    float *restrict sum = f->sum + i0, *restrict cnt = f->cnt + i0;
    float *restrict g0 = f->rgb + i0, *restrict g1 = g0 + hw, *restrict g2 = g1 + hw;
    for (Py_ssize_t i = 0; i < m; i++) {
        sum[i] = sum[i] * fac[i] + s[i];
        cnt[i] = cnt[i] * fac[i] + cn[i];
        g0[i] = g0[i] * fac[i] + r0[i];
        g1[i] = g1[i] * fac[i] + r1[i];
        g2[i] = g2[i] * fac[i] + r2[i];
    }
}

/* fold(lg, n, hw, d0, lo, hi, clo, chi, soft, vol, V, sv, sp, sc, view_w, best, arg, ref, sum, cnt, rgb):
 * the planes d0..d0+n-1 (logits lg, plane j at j * hw; warped views vol laid out as in pair_stats)
 * folded into the running sums (cost.PlaneSums; lo, hi: the per-pixel bounds, int16, or 0 for none;
 * clo, chi: the planes free of the soft cost, int16, or 0 for none: lg less soft per plane past
 * them, in place). */
static PyObject *fold(PyObject *self, PyObject *args) {
    unsigned long long lgp, lop, hip, clop, chip, vp, bp, ap, rp, sp_, cp, gp;
    Fold f;
    PyObject *vw;
    if (!PyArg_ParseTuple(args, "KnnnKKKKfKnnnnOKKKKKK", &lgp, &f.n, &f.hw, &f.d0, &lop, &hip, &clop, &chip, &f.soft,
                          &vp, &f.V, &f.sv, &f.sp, &f.sc, &vw, &bp, &ap, &rp, &sp_, &cp, &gp))
        return NULL;
    if ((clop != 0) != (chip != 0) || (clop && !lop)) {
        PyErr_SetString(PyExc_ValueError, "fold: both soft bounds, and only with the bounds");
        return NULL;
    }
    if (f.n < 1 || f.n > MAX_CHUNK || f.V < 1 || f.V > MAX_VIEWS) {
        PyErr_SetString(PyExc_ValueError, "fold: 1-16 planes and 1-8 views");
        return NULL;
    }
    if (read_weights(vw, f.V, f.vw) < 0) return NULL;
    f.lg = (float *)(uintptr_t)lgp;
    f.lo = (const int16_t *)(uintptr_t)lop;
    f.hi = (const int16_t *)(uintptr_t)hip;
    f.clo = (const int16_t *)(uintptr_t)clop;
    f.chi = (const int16_t *)(uintptr_t)chip;
    f.vol = (const float *)(uintptr_t)vp;
    f.best = (float *)(uintptr_t)bp;
    f.arg = (int64_t *)(uintptr_t)ap;
    f.ref = (float *)(uintptr_t)rp;
    f.sum = (float *)(uintptr_t)sp_;
    f.cnt = (float *)(uintptr_t)cp;
    f.rgb = (float *)(uintptr_t)gp;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i0 = 0; i0 < f.hw; i0 += BLOCK)
        fold_block(&f, i0, f.hw - i0 < BLOCK ? f.hw - i0 : BLOCK);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* --- the colour window's planes at full resolution --------------------------------------------- */

/* window_plane(arg, h, w, lo, hi, o, D, inv, H, W, planes, u, lg): offset o of colour._window_plane.
 * Each pixel of the (H, W) maps takes the small pixel of the (h, w) ones that cv2's INTER_NEAREST
 * enlargement takes (resizeNN: floor(x / (W / w)) in double, at most w - 1; rows alike); there
 * p = arg + o (arg: int64 best planes); planes = p clamped to 0..D-1 (as float), u = inv[that]
 * (float32, D), and lg (the enlarged logits, float32, H * W) set to -inf where p is outside
 * 0..D-1 or the bounds lo..hi (int16 maps of (h, w), or 0 for none), or where lg <= -0.5e4. */
static PyObject *window_plane(PyObject *self, PyObject *args) {
    unsigned long long ap, lop, hip, ip, pp, up, lp;
    Py_ssize_t h, w, o, D, H, W;
    if (!PyArg_ParseTuple(args, "KnnKKnnKnnKKK", &ap, &h, &w, &lop, &hip, &o, &D, &ip, &H, &W, &pp, &up, &lp))
        return NULL;
    if (h < 1 || w < 1 || H < 1 || W < 1 || D < 1 || (lop != 0) != (hip != 0)) {
        PyErr_SetString(PyExc_ValueError, "window_plane: sizes of at least 1, both bounds or none");
        return NULL;
    }
    Py_ssize_t *xs = malloc((size_t)W * sizeof(Py_ssize_t));
    if (!xs) return PyErr_NoMemory();
    const int64_t *arg = (const int64_t *)(uintptr_t)ap;
    const int16_t *lo = (const int16_t *)(uintptr_t)lop, *hi = (const int16_t *)(uintptr_t)hip;
    const float *inv = (const float *)(uintptr_t)ip;
    float *planes = (float *)(uintptr_t)pp, *u = (float *)(uintptr_t)up, *lg = (float *)(uintptr_t)lp;
    Py_BEGIN_ALLOW_THREADS
    double ifx = 1. / ((double)W / (double)w), ify = 1. / ((double)H / (double)h);
    for (Py_ssize_t x = 0; x < W; x++) {
        Py_ssize_t sx = (Py_ssize_t)floor((double)x * ifx);
        xs[x] = sx < w - 1 ? sx : w - 1;
    }
    for (Py_ssize_t y = 0; y < H; y++) {
        Py_ssize_t sy = (Py_ssize_t)floor((double)y * ify);
        Py_ssize_t row = (sy < h - 1 ? sy : h - 1) * w;
        float *pl = planes + y * W, *ur = u + y * W, *lr = lg + y * W;
        for (Py_ssize_t x = 0; x < W; x++) {
            Py_ssize_t i = row + xs[x];
            int64_t p = arg[i] + o;
            int inside = p >= 0 && p < D && (!lo || (p >= lo[i] && p <= hi[i]));
            int64_t pc = p < 0 ? 0 : (p > D - 1 ? D - 1 : p);
            pl[x] = (float)pc;
            ur[x] = inv[pc];
            if (!inside || lr[x] <= -0.5e4f) lr[x] = -INFINITY;
        }
    }
    Py_END_ALLOW_THREADS
    free(xs);
    Py_RETURN_NONE;
}

/* window_share(lg, D, hw, arg, lo, hi, reach, ref, sum, out): cost.window_share: per pixel, the
 * share of its soft-argmin weight sum on the planes within reach of its best one arg (int64): the
 * weights exp_cut(lg - ref) (lg: D maps of hw, plane d at d * hw) of the planes p = arg - reach ..
 * arg + reach within 0..D-1 and the bounds lo..hi (int16, or 0 for none) with lg over -0.5e4,
 * added in that order, over sum, clamped to [0, 1]; 1 where sum is not positive. */
static PyObject *window_share(PyObject *self, PyObject *args) {
    unsigned long long lp, ap, lop, hip, rp, sp_, op;
    Py_ssize_t D, hw, reach;
    if (!PyArg_ParseTuple(args, "KnnKKKnKKK", &lp, &D, &hw, &ap, &lop, &hip, &reach, &rp, &sp_, &op)) return NULL;
    if (D < 1 || hw < 1 || reach < 0 || (lop != 0) != (hip != 0)) {
        PyErr_SetString(PyExc_ValueError, "window_share: planes and pixels, reach >= 0, both bounds or none");
        return NULL;
    }
    const float *lg = (const float *)(uintptr_t)lp, *ref = (const float *)(uintptr_t)rp;
    const float *sum = (const float *)(uintptr_t)sp_;
    const int64_t *arg = (const int64_t *)(uintptr_t)ap;
    const int16_t *lo = (const int16_t *)(uintptr_t)lop, *hi = (const int16_t *)(uintptr_t)hip;
    float *out = (float *)(uintptr_t)op;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < hw; i++) {
        float acc = 0.0f;
        for (Py_ssize_t o = -reach; o <= reach; o++) {
            int64_t p = arg[i] + o;
            if (p < 0 || p >= D || (lo && (p < lo[i] || p > hi[i]))) continue;
            float l = lg[p * hw + i];
            if (l <= -0.5e4f) continue;
            float x = l - ref[i];
            acc += exp_cut(x < -41.0f ? -41.0f : x);
        }
        float s = sum[i];
        float q = acc / (s > 1e-30f ? s : 1e-30f);
        out[i] = s > 0.0f ? (q < 0.0f ? 0.0f : (q > 1.0f ? 1.0f : q)) : 1.0f;
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* --- the colour window's soft-argmin ---------------------------------------------------------- */

#define MAX_WINDOW 16

typedef struct {
    const float *c, *valid, *lg, *planes; /* c (K, V, 3, m), valid (K, V, m), lg and planes k * sk apart */
    Py_ssize_t K, V, m, sk;
    float vw[MAX_VIEWS], sharpen, floor_;
    float *sum, *idx, *cnt, *rgb, *ref; /* rgb: 3 maps, m apart */
} Window;

VECTOR_CLONES
static void window_block(const Window *f, Py_ssize_t i0, Py_ssize_t b) {
    float l[MAX_WINDOW][BLOCK], mx[BLOCK], rf[BLOCK], e[BLOCK], np_[BLOCK];
    float s[BLOCK], ix[BLOCK], cn[BLOCK], r0[BLOCK], r1[BLOCK], r2[BLOCK];
    const Py_ssize_t K = f->K, V = f->V, m = f->m;
    const float sixth = (float)(1.0 / 6.0);
    for (Py_ssize_t k = 0; k < K; k++) {
        const float *restrict src = f->lg + k * f->sk + i0;
        float *restrict lk = l[k];
        for (Py_ssize_t i = 0; i < b; i++) lk[i] = src[i];
    }
    for (Py_ssize_t i = 0; i < b; i++) rf[i] = l[0][i];
    for (Py_ssize_t k = 1; k < K; k++)
        for (Py_ssize_t i = 0; i < b; i++) rf[i] = l[k][i] > rf[i] ? l[k][i] : rf[i];
    if (f->sharpen > 0 && V > 1) { /* colour.pixel_errors, subtracted times sharpen / temperature / 3 */
        for (Py_ssize_t k = 0; k < K; k++) {
            for (Py_ssize_t i = 0; i < b; i++) e[i] = np_[i] = 0.0f;
            for (Py_ssize_t x = 0; x < V; x++)
                for (Py_ssize_t y = x + 1; y < V; y++) {
                    const float *restrict a = f->c + ((k * V + x) * 3) * m + i0;
                    const float *restrict c = f->c + ((k * V + y) * 3) * m + i0;
                    const float *restrict va = f->valid + (k * V + x) * m + i0;
                    const float *restrict vb = f->valid + (k * V + y) * m + i0;
                    for (Py_ssize_t i = 0; i < b; i++) {
                        float d = (fabsf(a[i] - c[i]) + fabsf(a[m + i] - c[m + i]))
                                  + fabsf(a[2 * m + i] - c[2 * m + i]);
                        float br = (((a[i] + c[i]) + (a[m + i] + c[m + i])) + (a[2 * m + i] + c[2 * m + i])) * sixth
                                   + f->floor_;
                        float pm = va[i] * vb[i];
                        if (V == 2) {
                            e[i] = (d / br) * pm;
                        } else {
                            e[i] += (d / br) * pm;
                            np_[i] += pm;
                        }
                    }
                }
            float *restrict lk = l[k];
            if (V == 2) {
                for (Py_ssize_t i = 0; i < b; i++) lk[i] = lk[i] - f->sharpen * e[i];
            } else {
                for (Py_ssize_t i = 0; i < b; i++) {
                    float q = np_[i] < 1.0f ? 1.0f : np_[i];
                    lk[i] = lk[i] - f->sharpen * (e[i] / q);
                }
            }
        }
    }
    for (Py_ssize_t i = 0; i < b; i++) mx[i] = l[0][i];
    for (Py_ssize_t k = 1; k < K; k++)
        for (Py_ssize_t i = 0; i < b; i++) mx[i] = l[k][i] > mx[i] ? l[k][i] : mx[i];
    for (Py_ssize_t i = 0; i < b; i++) {
        mx[i] = isfinite(rf[i]) ? mx[i] : 0.0f;
        s[i] = ix[i] = cn[i] = r0[i] = r1[i] = r2[i] = 0.0f;
    }
    for (Py_ssize_t k = 0; k < K; k++) {
        float *restrict lk = l[k];
        const float *restrict pk = f->planes + k * f->sk + i0;
        for (Py_ssize_t i = 0; i < b; i++) {
            float w = exp_cut(lk[i] - mx[i]);
            lk[i] = w;
            s[i] += w;
            ix[i] += w * pk[i];
        }
        for (Py_ssize_t v = 0; v < V; v++) {
            const float *restrict q = f->c + ((k * V + v) * 3) * m + i0;
            const float *restrict va = f->valid + (k * V + v) * m + i0;
            const float wv = f->vw[v];
            for (Py_ssize_t i = 0; i < b; i++) {
                float mv = (va[i] * lk[i]) * wv;
                cn[i] += mv;
                r0[i] += q[i] * mv;
                r1[i] += q[m + i] * mv;
                r2[i] += q[2 * m + i] * mv;
            }
        }
    }
    for (Py_ssize_t i = 0; i < b; i++) {
        f->sum[i0 + i] = s[i];
        f->idx[i0 + i] = ix[i];
        f->cnt[i0 + i] = cn[i];
        f->rgb[i0 + i] = r0[i];
        f->rgb[m + i0 + i] = r1[i];
        f->rgb[2 * m + i0 + i] = r2[i];
        f->ref[i0 + i] = rf[i];
    }
}

/* window(c, valid, lg, planes, sk, K, V, m, view_w, sharpen, floor, sum, idx, cnt, rgb, ref): the
 * soft-argmin sums of m pixels over their K window planes (colour.window_blend): colours c
 * (K, V, 3, m) and validity (K, V, m) contiguous, logits and plane numbers lg, planes (plane k at
 * k * sk); sharpen: sharpen / temperature / 3 (0: off). */
static PyObject *window(PyObject *self, PyObject *args) {
    unsigned long long cp, vp, lp, pp, sp_, ip, np, rp, fp;
    Window f;
    PyObject *vw;
    if (!PyArg_ParseTuple(args, "KKKKnnnnOffKKKKK", &cp, &vp, &lp, &pp, &f.sk, &f.K, &f.V, &f.m, &vw, &f.sharpen,
                          &f.floor_, &sp_, &ip, &np, &rp, &fp))
        return NULL;
    if (f.K < 1 || f.K > MAX_WINDOW || f.V < 1 || f.V > MAX_VIEWS) {
        PyErr_SetString(PyExc_ValueError, "window: 1-16 planes and 1-8 views");
        return NULL;
    }
    if (read_weights(vw, f.V, f.vw) < 0) return NULL;
    f.c = (const float *)(uintptr_t)cp;
    f.valid = (const float *)(uintptr_t)vp;
    f.lg = (const float *)(uintptr_t)lp;
    f.planes = (const float *)(uintptr_t)pp;
    f.sum = (float *)(uintptr_t)sp_;
    f.idx = (float *)(uintptr_t)ip;
    f.cnt = (float *)(uintptr_t)np;
    f.rgb = (float *)(uintptr_t)rp;
    f.ref = (float *)(uintptr_t)fp;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i0 = 0; i0 < f.m; i0 += BLOCK)
        window_block(&f, i0, f.m - i0 < BLOCK ? f.m - i0 : BLOCK);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* --- the plane placement's coarse matching (matching.plane_errors, matching.best_view_costs) ----- */

VECTOR_CLONES
static void plan_errors_plane(const float *restrict v0, const float *restrict v1, const float *restrict v2,
                              const float *restrict r0, const float *restrict r1, const float *restrict r2,
                              const float *restrict rs, const float *restrict valid, Py_ssize_t n, float floor3,
                              float *restrict out) {
    for (Py_ssize_t i = 0; i < n; i++) {
        float e = (fabsf(v0[i] - r0[i]) + fabsf(v1[i] - r1[i])) + fabsf(v2[i] - r2[i]);
        float den = ((((v0[i] + v1[i]) + v2[i]) + rs[i]) * 0.5f) + floor3;
        out[i] = (e / den) * valid[i];
    }
}

/* plan_errors(vol, Vo, Dc, hw, ref, floor3, stack, ss, off): for view j, plane d, the matching
 * error against ref (3 maps of hw floats) of vol (Vo, Dc, 3, hw), normalised by the mean brightness
 * plus floor3, times the validity, into stack: view j's errors at j * 2 * ss + d * sd + off, its
 * validity ss later (sd = ss / Dc: the stack (Vo, 2, Dc, h + 2 pad, w), off = pad * w). */
static PyObject *plan_errors(PyObject *self, PyObject *args) {
    unsigned long long vp, rp, sp_;
    Py_ssize_t Vo, Dc, hw, ss, off;
    float floor3;
    if (!PyArg_ParseTuple(args, "KnnnKfKnn", &vp, &Vo, &Dc, &hw, &rp, &floor3, &sp_, &ss, &off)) return NULL;
    if (Vo < 1 || Dc < 1 || hw < 1) {
        PyErr_SetString(PyExc_ValueError, "plan_errors: no view, plane or pixel");
        return NULL;
    }
    const float *vol = (const float *)(uintptr_t)vp, *ref = (const float *)(uintptr_t)rp;
    float *stack = (float *)(uintptr_t)sp_;
    const Py_ssize_t sd = ss / Dc;
    float *rs = NULL;
    Py_BEGIN_ALLOW_THREADS
    rs = (float *)malloc(hw * sizeof(float));
    if (rs) {
        for (Py_ssize_t i = 0; i < hw; i++) rs[i] = (ref[i] + ref[hw + i]) + ref[2 * hw + i];
        for (Py_ssize_t j = 0; j < Vo; j++)
            for (Py_ssize_t d = 0; d < Dc; d++) {
                const float *v = vol + (j * Dc + d) * 3 * hw;
                float *e = stack + j * 2 * ss + d * sd + off;
                plan_errors_plane(v, v + hw, v + 2 * hw, ref, ref + hw, ref + 2 * hw, rs, e + ss, hw, floor3, e);
            }
    }
    Py_END_ALLOW_THREADS
    if (!rs) return PyErr_NoMemory();
    free(rs);
    Py_RETURN_NONE;
}

VECTOR_CLONES
static void best_view_plane(const float *restrict num, const float *restrict den, Py_ssize_t n, float half, int first,
                            float *restrict cost, float *restrict dmax) {
    for (Py_ssize_t i = 0; i < n; i++) {
        float dc = den[i] < 1e-6f ? 1e-6f : den[i];
        float c = den[i] < half ? INFINITY : num[i] / dc;
        if (first) {
            cost[i] = c;
            dmax[i] = den[i];
        } else {
            cost[i] = c < cost[i] ? c : cost[i];
            dmax[i] = den[i] > dmax[i] ? den[i] : dmax[i];
        }
    }
}

/* plan_best_view(boxed, Vo, Dc, hw, ss, off, half, cost, dmax): over the views j, the least windowed
 * cost (num / den, +inf where den < half) and the greatest den of each plane d's hw pixels, from
 * the box sums boxed laid out as plan_errors' stack, into cost and dmax (Dc, hw). */
static PyObject *plan_best_view(PyObject *self, PyObject *args) {
    unsigned long long bp, cp, dp;
    Py_ssize_t Vo, Dc, hw, ss, off;
    float half;
    if (!PyArg_ParseTuple(args, "KnnnnnfKK", &bp, &Vo, &Dc, &hw, &ss, &off, &half, &cp, &dp)) return NULL;
    if (Vo < 1 || Dc < 1 || hw < 1) {
        PyErr_SetString(PyExc_ValueError, "plan_best_view: no view, plane or pixel");
        return NULL;
    }
    const float *boxed = (const float *)(uintptr_t)bp;
    float *cost = (float *)(uintptr_t)cp, *dmax = (float *)(uintptr_t)dp;
    const Py_ssize_t sd = ss / Dc;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t d = 0; d < Dc; d++)
        for (Py_ssize_t j = 0; j < Vo; j++) {
            const float *num = boxed + j * 2 * ss + d * sd + off;
            best_view_plane(num, num + ss, hw, half, j == 0, cost + d * hw, dmax + d * hw);
        }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* --- the matching window's sums (cost.window_sums) ------------------------------------------- */

#define MAX_PASSES 4
#define MAX_SIDE 63 /* of the window's boxes (odd) */

/* Eight floats: a row's sums of m terms each, kept in registers over the terms. */
typedef float f8 __attribute__((vector_size(32)));
#define LOAD8(v, p) memcpy(&(v), (p), sizeof(f8))

/* acc[x] = sum of in[x .. x + m - 1] for x < w (in padded: w + m - 1 floats) */
VECTOR_CLONES
static void sum_shifted(const float *restrict in, Py_ssize_t w, Py_ssize_t m, float *restrict acc) {
    Py_ssize_t x = 0;
    for (; x + 32 <= w; x += 32) { /* four sums at once: their additions do not wait on each other */
        f8 s0, s1, s2, s3, t0, t1, t2, t3;
        LOAD8(s0, in + x);
        LOAD8(s1, in + x + 8);
        LOAD8(s2, in + x + 16);
        LOAD8(s3, in + x + 24);
        for (Py_ssize_t j = 1; j < m; j++) {
            LOAD8(t0, in + x + j);
            LOAD8(t1, in + x + 8 + j);
            LOAD8(t2, in + x + 16 + j);
            LOAD8(t3, in + x + 24 + j);
            s0 += t0;
            s1 += t1;
            s2 += t2;
            s3 += t3;
        }
        memcpy(acc + x, &s0, sizeof s0);
        memcpy(acc + x + 8, &s1, sizeof s1);
        memcpy(acc + x + 16, &s2, sizeof s2);
        memcpy(acc + x + 24, &s3, sizeof s3);
    }
    for (; x + 8 <= w; x += 8) {
        f8 s, t;
        LOAD8(s, in + x);
        for (Py_ssize_t j = 1; j < m; j++) {
            LOAD8(t, in + x + j);
            s += t;
        }
        memcpy(acc + x, &s, sizeof s);
    }
    for (; x < w; x++) {
        float s = in[x];
        for (Py_ssize_t j = 1; j < m; j++) s += in[x + j];
        acc[x] = s;
    }
}

/* The running column sums: acc = (acc + add) - sub, then out = acc * scale. */
VECTOR_CLONES
static void slide_rows(float *restrict acc, const float *restrict add, const float *restrict sub, Py_ssize_t w,
                       float scale, float *restrict out) {
    for (Py_ssize_t x = 0; x < w; x++) {
        float a = (acc[x] + add[x]) - sub[x];
        acc[x] = a;
        out[x] = a * scale;
    }
}

/* The column sums afresh: acc = the sum over rows[0 .. n - 1] (n >= 1), out = acc * scale. */
VECTOR_CLONES
static void sum_rows(const float *const *rows, Py_ssize_t n, Py_ssize_t w, float scale, float *restrict acc,
                     float *restrict out) {
    Py_ssize_t x = 0;
    for (; x + 32 <= w; x += 32) { /* four sums at once, as in sum_shifted */
        f8 s0, s1, s2, s3, t0, t1, t2, t3;
        LOAD8(s0, rows[0] + x);
        LOAD8(s1, rows[0] + x + 8);
        LOAD8(s2, rows[0] + x + 16);
        LOAD8(s3, rows[0] + x + 24);
        for (Py_ssize_t i = 1; i < n; i++) {
            const float *r = rows[i] + x;
            LOAD8(t0, r);
            LOAD8(t1, r + 8);
            LOAD8(t2, r + 16);
            LOAD8(t3, r + 24);
            s0 += t0;
            s1 += t1;
            s2 += t2;
            s3 += t3;
        }
        memcpy(acc + x, &s0, sizeof s0);
        memcpy(acc + x + 8, &s1, sizeof s1);
        memcpy(acc + x + 16, &s2, sizeof s2);
        memcpy(acc + x + 24, &s3, sizeof s3);
        s0 *= scale;
        s1 *= scale;
        s2 *= scale;
        s3 *= scale;
        memcpy(out + x, &s0, sizeof s0);
        memcpy(out + x + 8, &s1, sizeof s1);
        memcpy(out + x + 16, &s2, sizeof s2);
        memcpy(out + x + 24, &s3, sizeof s3);
    }
    for (; x < w; x++) {
        float s = rows[0][x];
        for (Py_ssize_t i = 1; i < n; i++) s += rows[i][x];
        acc[x] = s;
        out[x] = s * scale;
    }
}

#define ANCHOR 8 /* column sums made afresh every ANCHOR rows: a running sum's rounding drifts */

/* One (h, w) map: `passes` m x m box filters in a row, zero outside the map after each, the whole
 * scaled by 1 / m^(2 (passes - 1)) (the first a sum, the others means). Separable and linear, so
 * the passes along rows come first (each row in L1: direct sums of m terms), then those along the
 * columns, streamed, as running sums (add the row entering the window, subtract the one leaving)
 * made afresh every ANCHOR rows and near the map's top and bottom: stage k keeps the last m + 1
 * rows of stage k - 1 in a ring. buf: passes (m + 2) w + 2 (w + m) floats. */
static void window_map(const float *src, float *dst, Py_ssize_t h, Py_ssize_t w, Py_ssize_t m, int passes,
                       float *buf) {
    const Py_ssize_t r = m / 2, pw = w + m - 1, ring_n = m + 1, ring_sz = ring_n * w;
    float *ring = buf, *accs = buf + (Py_ssize_t)passes * ring_sz, *pa = accs + (Py_ssize_t)passes * w,
          *pb = pa + pw;
    const float scale = (float)pow(1.0 / (double)(m * m), (double)(passes - 1));
    const float *rows[MAX_SIDE];
    memset(pa, 0, 2 * pw * sizeof(float));
    for (Py_ssize_t t = 0; t < h + (Py_ssize_t)passes * r; t++) {
        for (int k = 0; k < passes + 1; k++) {
            Py_ssize_t y = t - k * r; /* the row stage k makes at this step */
            if (y < 0 || y >= h) continue;
            if (k == 0) { /* the passes along the row, into stage 0's ring */
                memcpy(pa + r, src + y * w, w * sizeof(float));
                float *a = pa, *b = pb;
                for (int p = 0; p < passes; p++) {
                    float *out = p == passes - 1 ? ring + (y % ring_n) * w : b + r;
                    sum_shifted(a, w, m, out);
                    float *tmp = a; a = b; b = tmp;
                }
                continue;
            }
            const float *prev = ring + (Py_ssize_t)(k - 1) * ring_sz;
            float *acc = accs + (Py_ssize_t)(k - 1) * w;
            float *out = k == passes ? dst + y * w : ring + (Py_ssize_t)k * ring_sz + (y % ring_n) * w;
            float sc = k == passes ? scale : 1.0f;
            if (y % ANCHOR && m > 3 && y - r - 1 >= 0 && y + r < h) { /* a row enters, one leaves */
                slide_rows(acc, prev + ((y + r) % ring_n) * w, prev + ((y - r - 1) % ring_n) * w, w, sc, out);
            } else { /* afresh (and within r of the top or bottom, and for m <= 3: no dearer) */
                Py_ssize_t y0 = y - r < 0 ? 0 : y - r, y1 = y + r >= h ? h - 1 : y + r, n = 0;
                for (Py_ssize_t q = y0; q <= y1; q++) rows[n++] = prev + (q % ring_n) * w;
                sum_rows(rows, n, w, sc, acc, out);
            }
        }
    }
}

/* window_sums(src, ss, sd, dst, ts, td, C, n, h, w, m, passes): for c < C, d < n the map at
 * src + c * ss + d * sd (h * w floats) through `window_map` into dst + c * ts + d * td. */
static PyObject *window_sums(PyObject *self, PyObject *args) {
    unsigned long long sp_, dp;
    Py_ssize_t ss, sd, ts, td, C, n, h, w, m;
    int passes;
    if (!PyArg_ParseTuple(args, "KnnKnnnnnnni", &sp_, &ss, &sd, &dp, &ts, &td, &C, &n, &h, &w, &m, &passes))
        return NULL;
    if (h < 1 || w < 1 || m < 1 || m > MAX_SIDE || !(m & 1) || passes < 1 || passes > MAX_PASSES) {
        PyErr_SetString(PyExc_ValueError, "window_sums: an odd side of 1 to 63 and 1 to 4 passes");
        return NULL;
    }
    const float *src = (const float *)(uintptr_t)sp_;
    float *dst = (float *)(uintptr_t)dp;
    float *buf = NULL;
    Py_BEGIN_ALLOW_THREADS
    buf = (float *)malloc(((Py_ssize_t)passes * (m + 2) * w + 2 * (w + m)) * sizeof(float));
    if (buf)
        for (Py_ssize_t c = 0; c < C; c++)
            for (Py_ssize_t d = 0; d < n; d++)
                window_map(src + c * ss + d * sd, dst + c * ts + d * td, h, w, m, passes, buf);
    Py_END_ALLOW_THREADS
    if (!buf) return PyErr_NoMemory();
    free(buf);
    Py_RETURN_NONE;
}

static PyObject *exp_floats(PyObject *self, PyObject *args) {
    unsigned long long xp, op;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "KnK", &xp, &n, &op)) return NULL;
    const float *x = (const float *)(uintptr_t)xp;
    float *o = (float *)(uintptr_t)op;
    for (Py_ssize_t i = 0; i < n; i++) o[i] = fexp(x[i]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"pair_stats", pair_stats, METH_VARARGS, "The pairs' matching statistics of a chunk of planes."},
    {"logits", logits, METH_VARARGS, "Logits of a chunk of planes from its box sums."},
    {"fold", fold, METH_VARARGS, "A chunk's logits folded into the running sums."},
    {"window", window, METH_VARARGS, "The colour window's soft-argmin sums of a band of pixels."},
    {"window_plane", window_plane, METH_VARARGS, "One of the colour window's planes at full resolution."},
    {"window_share", window_share, METH_VARARGS, "The share of each pixel's weight on its colour window's planes."},
    {"plan_errors", plan_errors, METH_VARARGS, "The plane placement's matching errors of one camera's sweep."},
    {"plan_best_view", plan_best_view, METH_VARARGS, "The best view's windowed cost of one camera's sweep."},
    {"window_sums", window_sums, METH_VARARGS, "The matching window's sums of a chunk's maps."},
    {"exp_floats", exp_floats, METH_VARARGS, "exp of n floats, as the kernels compute it (for tests)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fused", "Fused kernels of the classical renderer.", -1,
                                    methods};

/* The kernels' interface version: kernels.py uses a built module only if it has the version it
 * was written for (an install built from an older _fused.c is left unused, not called wrongly). */
#define KERNELS_VERSION 5

PyMODINIT_FUNC PyInit__fused(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "VERSION", KERNELS_VERSION) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
