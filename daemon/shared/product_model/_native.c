/* The control tick's inner loops in C. Each has its numpy twin, the reference it is tested
 * against and the fallback where this module is not built: the same arithmetic, in the same
 * order, built with -ffp-contract=off so that no multiply-add is fused and both round alike.
 *
 * Design protection (daemon/shared/product_model/protection.py): the signed distance of bucket
 * samples to a patch of the design TIN.
 *
 * clearances(points, features, K, group_size, within, inside_eps): groups of local points.
 * pose_clearances(poses, features, K, along, across, bottom_offset, origin_x, origin_y,
 *                 within, inside_eps): the bucket's samples at body-frame poses.
 *   points     C-contiguous float64 (M, 3): local X, Y (from the TIN's origin) and H
 *   features   C-contiguous float64 (F, K): the patch's per-triangle rows, in the order of
 *              protection._FEATURES
 *   returns    a list, per group or pose, of (signed_m, vertical_m, sample, uncovered, x, y, h):
 *              the smallest signed distance over the points with design under them, the
 *              signed vertical distance of that point, its index in the group (-1 and NaNs
 *              when none has design under it), how many have none, and the point (local).
 *
 * sweep_sample(lowest, ni, nj, x0, y0, cell, previous, sample): the terrain's sweep
 * (daemon/shared/product_model/terrain.py, EdgeSweep.add): one sample of the cutting edge, two
 * float64 (left and right end, site X, Y, H) each, rastered into `lowest` (a writable float64
 * buffer, one per cell of the ni x nj grid, +inf where nothing swept yet): the two triangles
 * from the previous sample (None for the first) and the cells under the edge itself, each
 * cell keeping the lowest edge height over it.
 *
 * lowest_clearance(h, ni, nj, x0, y0, cell, frame, x, y, z): the terrain under the bucket
 * (daemon/shared/product_model/terrain.py, TerrainGrid.least_height_above): body-frame points
 * (three float64 buffers of n) placed in the site by `frame` (12 float64: the origin's X, Y, H,
 * then the x, y and z axes' site components), each point's height above the lowest of the four
 * cell centres around it in the ni x nj grid `h` (float64, C order); returns the least of
 * them, NaN when no point has all four cells (with data) around it.
 *
 * bucket_clearances(h, ni, nj, x0, y0, cell, poses, l1, l2, l3, a, c, y): lowest_clearance of
 * the bucket's outline (daemon/estimation/state.py, Estimator.ground_clearances_after), worked
 * out from the boom, arm and bucket angles of each pose as kinematics._front_many works it
 * out (the outline's coefficients a and c and each point's y given): a float per pose.
 *
 * arc_fence(ground, rows, nx, x0, x_last, step, j0, ox, oz, margin, nearer): the ground along
 * the swing (daemon/cycle/arc.py, SwingGround.fence): `ground` the table's rows (float64, rows x
 * nx, the ground's body z at x0 + i step, the last at x_last), the bucket's outline (ox, oz: float64 of k) held as it is;
 * per row from j0 the outline's least height above the row (linear between the x, +inf beyond
 * the table, NaN where a NaN comes in), and the first row nearer than
 * min(margin, max(row j0's, 0)) - nearer: its index, or -1.
 * arc_plan_until(row, xs, nx, ox, oz, n, k, margin, nearer): SwingGround.plan_until's samples:
 * n outlines (ox, oz: float64 n x k) against one row (float64 of nx at the x `xs`, read as
 * numpy.interp reads it, -inf beyond): the first outline nearer than min(margin, outline 0's)
 * - nearer, or -1.
 *
 * For each point: the design's height under it (the largest of the triangles that cover it
 * in plan, so that a point on a shared edge reads the same in both versions), and the
 * distance to the nearest face, edge or vertex of the triangles whose plan box comes within
 * `within` of it, never more than the vertical distance. Built with -ffp-contract=off so that
 * no multiply-add is fused and both versions round alike.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

enum {
    AX, AY, AZ, UX, UY, UZ, VX, VY, VZ, WX, WY, WZ, NX, NY, NZ,
    M00, M01, M10, M11, DHB, DHC, UU, VV, WW, X_LO, X_HI, Y_LO, Y_HI, N_FEATURES
};

static double edge2(double gx, double gy, double gz, double ex, double ey, double ez, double ee, double gg)
{
    double ge = gx * ex + gy * ey + gz * ez;
    double t = ge / ee;
    double d2;
    if (t < 0.0) t = 0.0;
    if (t > 1.0) t = 1.0;
    d2 = gg - t * (2.0 * ge - t * ee);
    return d2 > 0.0 ? d2 : 0.0;
}

typedef struct {
    Py_ssize_t k;
    const double *ax, *ay, *az, *ux, *uy, *uz, *vx, *vy, *vz, *wx, *wy, *wz, *nx, *ny, *nz;
    const double *m00, *m01, *m10, *m11, *dhb, *dhc, *uu, *vv, *ww, *x_lo, *x_hi, *y_lo, *y_hi;
    double within, eps;
} Patch;

static int patch_from(Patch *t, const Py_buffer *feat, Py_ssize_t k_tris, double within, double eps)
{
    const double *f = (const double *)feat->buf;
    if (k_tris < 0 || feat->len != (Py_ssize_t)(N_FEATURES * k_tris * sizeof(double))) {
        PyErr_SetString(PyExc_ValueError, "clearance: the patch's features must be (F, K) float64");
        return -1;
    }
#define F(row) (f + (row) * k_tris)
    t->k = k_tris;
    t->ax = F(AX); t->ay = F(AY); t->az = F(AZ);
    t->ux = F(UX); t->uy = F(UY); t->uz = F(UZ);
    t->vx = F(VX); t->vy = F(VY); t->vz = F(VZ);
    t->wx = F(WX); t->wy = F(WY); t->wz = F(WZ);
    t->nx = F(NX); t->ny = F(NY); t->nz = F(NZ);
    t->m00 = F(M00); t->m01 = F(M01); t->m10 = F(M10); t->m11 = F(M11);
    t->dhb = F(DHB); t->dhc = F(DHC); t->uu = F(UU); t->vv = F(VV); t->ww = F(WW);
    t->x_lo = F(X_LO); t->x_hi = F(X_HI); t->y_lo = F(Y_LO); t->y_hi = F(Y_HI);
#undef F
    t->within = within;
    t->eps = eps;
    return 0;
}

/* The signed distance of one local point to the patch; 0 when no triangle covers it. */
static int point_clearance(const Patch *t, double qx, double qy, double qz, double *signed_m, double *dv_m)
{
    double height = -INFINITY, best2 = INFINITY, dist, dv;
    double within = t->within, eps = t->eps;
    Py_ssize_t k;
    for (k = 0; k < t->k; k++) {
        double rx, ry, rz, l1, l2, dp, fx, fy, gg, d2;
        if (t->x_lo[k] > qx + within || t->x_hi[k] < qx - within || t->y_lo[k] > qy + within || t->y_hi[k] < qy - within)
            continue;
        rx = qx - t->ax[k];
        ry = qy - t->ay[k];
        rz = qz - t->az[k];
        l1 = t->m00[k] * rx + t->m01[k] * ry;
        l2 = t->m10[k] * rx + t->m11[k] * ry;
        if (l1 >= -eps && l2 >= -eps && l1 + l2 <= 1.0 + eps) {
            double h = t->az[k] + l1 * t->dhb[k] + l2 * t->dhc[k];
            if (h > height)
                height = h;
        }
        dp = rx * t->nx[k] + ry * t->ny[k] + rz * t->nz[k];
        fx = rx - dp * t->nx[k];
        fy = ry - dp * t->ny[k];
        l1 = t->m00[k] * fx + t->m01[k] * fy;
        l2 = t->m10[k] * fx + t->m11[k] * fy;
        if (l1 >= 0.0 && l2 >= 0.0 && l1 + l2 <= 1.0 && dp * dp < best2)
            best2 = dp * dp;
        gg = rx * rx + ry * ry + rz * rz;
        d2 = edge2(rx, ry, rz, t->ux[k], t->uy[k], t->uz[k], t->uu[k], gg);
        if (d2 < best2) best2 = d2;
        d2 = edge2(rx, ry, rz, t->vx[k], t->vy[k], t->vz[k], t->vv[k], gg);
        if (d2 < best2) best2 = d2;
        {
            double sx = rx - t->ux[k], sy = ry - t->uy[k], sz = rz - t->uz[k];
            d2 = edge2(sx, sy, sz, t->wx[k], t->wy[k], t->wz[k], t->ww[k], sx * sx + sy * sy + sz * sz);
            if (d2 < best2) best2 = d2;
        }
    }
    if (height == -INFINITY)
        return 0;
    dv = qz - height;
    dist = sqrt(best2);
    if (fabs(dv) < dist)
        dist = fabs(dv);
    *signed_m = dv < 0.0 ? -dist : dist;
    *dv_m = dv;
    return 1;
}

/* One group's result: (signed_m, vertical_m, sample, uncovered, x, y, h) of its lowest point. */
typedef struct {
    double signed_m, dv_m, x, y, h;
    Py_ssize_t sample, uncovered;
} Group;

static void group_add(Group *g, Py_ssize_t i, const Patch *t, double qx, double qy, double qz)
{
    double signed_m, dv;
    if (!point_clearance(t, qx, qy, qz, &signed_m, &dv)) {
        g->uncovered++;
        return;
    }
    if (g->sample < 0 || signed_m < g->signed_m) {
        g->signed_m = signed_m;
        g->dv_m = dv;
        g->sample = i;
        g->x = qx;
        g->y = qy;
        g->h = qz;
    }
}

static void group_init(Group *g)
{
    g->signed_m = g->dv_m = g->x = g->y = g->h = NAN;
    g->sample = -1;
    g->uncovered = 0;
}

/* The group's result as the list's item i: (signed, dv, sample, uncovered, x, y, h); -1 with
 * an exception set when it cannot be built. */
static int group_store(PyObject *list, Py_ssize_t i, const Group *g)
{
    PyObject *item = Py_BuildValue("(ddnnddd)", g->signed_m, g->dv_m, g->sample, g->uncovered, g->x, g->y, g->h);
    if (item == NULL)
        return -1;
    PyList_SET_ITEM(list, i, item);
    return 0;
}

/* clearances(points, features, K, group_size, within, eps): groups of given local points. */
static PyObject *clearances(PyObject *self, PyObject *args)
{
    Py_buffer pts, feat;
    Py_ssize_t k_tris, group, m, groups, g, i;
    double within, eps;
    Patch t;
    PyObject *out = NULL;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*nndd", &pts, &feat, &k_tris, &group, &within, &eps))
        return NULL;
    m = pts.len / (Py_ssize_t)(3 * sizeof(double));
    if (patch_from(&t, &feat, k_tris, within, eps) < 0)
        goto done;
    if (group <= 0 || pts.len != (Py_ssize_t)(3 * sizeof(double)) * m || m % group != 0) {
        PyErr_SetString(PyExc_ValueError, "clearances: the points must be whole groups of (3,) float64");
        goto done;
    }
    groups = m / group;
    out = PyList_New(groups);
    if (out == NULL)
        goto done;
    for (g = 0; g < groups; g++) {
        const double *p = (const double *)pts.buf + 3 * g * group;
        Group r;
        group_init(&r);
        for (i = 0; i < group; i++)
            group_add(&r, i, &t, p[3 * i], p[3 * i + 1], p[3 * i + 2]);
        if (group_store(out, g, &r) < 0) {
            Py_CLEAR(out);
            goto done;
        }
    }
done:
    PyBuffer_Release(&pts);
    PyBuffer_Release(&feat);
    return out;
}

/* pose_clearances(poses, features, K, along, across, bottom_offset, origin_x, origin_y, within, eps):
 * per pose 15 float64 (pin X, Y, H; ex; ey; ez; tip x, tip z, phi) in site coordinates; the
 * bucket's samples (along the bottom from the tip, across the width) placed at each pose as
 * `DesignProtection.samples_body` and `BodyFrame.to_site` place them, then shifted to the
 * patch's local coordinates. The point of each result is in local coordinates. */
static PyObject *pose_clearances(PyObject *self, PyObject *args)
{
    Py_buffer poses, feat, along, across;
    Py_ssize_t k_tris, n_poses, n, j, i;
    double bottom_offset, ox, oy, within, eps;
    Patch t;
    PyObject *out = NULL;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*ny*y*ddddd", &poses, &feat, &k_tris, &along, &across, &bottom_offset, &ox, &oy,
                          &within, &eps))
        return NULL;
    if (patch_from(&t, &feat, k_tris, within, eps) < 0)
        goto done;
    n = along.len / (Py_ssize_t)sizeof(double);
    n_poses = poses.len / (Py_ssize_t)(15 * sizeof(double));
    if (across.len != along.len || poses.len != n_poses * (Py_ssize_t)(15 * sizeof(double))) {
        PyErr_SetString(PyExc_ValueError, "pose_clearances: 15 float64 per pose, and as many across as along");
        goto done;
    }
    out = PyList_New(n_poses);
    if (out == NULL)
        goto done;
    for (j = 0; j < n_poses; j++) {
        const double *q = (const double *)poses.buf + 15 * j;
        const double *al = (const double *)along.buf, *ac = (const double *)across.buf;
        double a = q[14] + Py_MATH_PI - bottom_offset, ca = cos(a), sa = sin(a);
        Group r;
        group_init(&r);
        for (i = 0; i < n; i++) {
            double bx = q[12] + al[i] * ca, by = ac[i], bz = q[13] + al[i] * sa;
            double x = q[0] + bx * q[3] + by * q[6] + bz * q[9];
            double y = q[1] + bx * q[4] + by * q[7] + bz * q[10];
            double h = q[2] + bx * q[5] + by * q[8] + bz * q[11];
            group_add(&r, i, &t, x - ox, y - oy, h);
        }
        if (group_store(out, j, &r) < 0) {
            Py_CLEAR(out);
            goto done;
        }
    }
done:
    PyBuffer_Release(&poses);
    PyBuffer_Release(&feat);
    PyBuffer_Release(&along);
    PyBuffer_Release(&across);
    return out;
}


/* The terrain sweep's rasters (terrain.py: TerrainGrid._raster_triangle, _raster_edge). */
typedef struct {
    double *lowest;
    Py_ssize_t ni, nj;
    double x0, y0, c;
} Grid;

static void keep_lowest(const Grid *g, Py_ssize_t i, Py_ssize_t j, double h)
{
    double *cell = g->lowest + i * g->nj + j;
    if (h < *cell)
        *cell = h;
}

static void raster_triangle(const Grid *g, const double *a, const double *b, const double *d)
{
    double det = (b[0] - a[0]) * (d[1] - a[1]) - (d[0] - a[0]) * (b[1] - a[1]);
    double xmin, xmax, ymin, ymax;
    Py_ssize_t i0, i1, j0, j1, i, j;
    if (fabs(det) < 1e-12)
        return;
    xmin = fmin(a[0], fmin(b[0], d[0]));
    xmax = fmax(a[0], fmax(b[0], d[0]));
    ymin = fmin(a[1], fmin(b[1], d[1]));
    ymax = fmax(a[1], fmax(b[1], d[1]));
    i0 = (Py_ssize_t)ceil((xmin - g->x0) / g->c - 0.5);
    i1 = (Py_ssize_t)floor((xmax - g->x0) / g->c - 0.5);
    j0 = (Py_ssize_t)ceil((ymin - g->y0) / g->c - 0.5);
    j1 = (Py_ssize_t)floor((ymax - g->y0) / g->c - 0.5);
    if (i0 < 0) i0 = 0;
    if (j0 < 0) j0 = 0;
    if (i1 > g->ni - 1) i1 = g->ni - 1;
    if (j1 > g->nj - 1) j1 = g->nj - 1;
    for (i = i0; i <= i1; i++) {
        double px = g->x0 + ((double)i + 0.5) * g->c - a[0];
        for (j = j0; j <= j1; j++) {
            double py = g->y0 + ((double)j + 0.5) * g->c - a[1];
            double l1 = ((d[1] - a[1]) * px - (d[0] - a[0]) * py) / det;
            double l2 = (-(b[1] - a[1]) * px + (b[0] - a[0]) * py) / det;
            if (l1 >= -1e-12 && l2 >= -1e-12 && l1 + l2 <= 1 + 1e-12)
                keep_lowest(g, i, j, a[2] + l1 * (b[2] - a[2]) + l2 * (d[2] - a[2]));
        }
    }
}

static void raster_edge(const Grid *g, const double *a, const double *b)
{
    double ex = b[0] - a[0], ey = b[1] - a[1];
    double length2 = ex * ex + ey * ey, length;
    Py_ssize_t i0, i1, j0, j1, i, j;
    if (length2 < 1e-18)
        return;
    length = sqrt(length2);
    i0 = (Py_ssize_t)floor((fmin(a[0], b[0]) - g->x0) / g->c - 1.0);
    i1 = (Py_ssize_t)ceil((fmax(a[0], b[0]) - g->x0) / g->c);
    j0 = (Py_ssize_t)floor((fmin(a[1], b[1]) - g->y0) / g->c - 1.0);
    j1 = (Py_ssize_t)ceil((fmax(a[1], b[1]) - g->y0) / g->c);
    if (i0 < 0) i0 = 0;
    if (j0 < 0) j0 = 0;
    if (i1 > g->ni - 1) i1 = g->ni - 1;
    if (j1 > g->nj - 1) j1 = g->nj - 1;
    for (i = i0; i <= i1; i++) {
        double px = g->x0 + ((double)i + 0.5) * g->c - a[0];
        for (j = j0; j <= j1; j++) {
            double py = g->y0 + ((double)j + 0.5) * g->c - a[1];
            double t = (px * ex + py * ey) / length2;
            double dist = fabs(px * ey - py * ex) / length;
            if (t >= 0.0 && t <= 1.0 && dist < 0.5 * g->c - 1e-9)
                keep_lowest(g, i, j, a[2] + t * (b[2] - a[2]));
        }
    }
}

static PyObject *sweep_sample(PyObject *self, PyObject *args)
{
    Py_buffer low, cur, prev = {0};
    PyObject *prev_obj;
    Grid g;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*nndddOy*", &low, &g.ni, &g.nj, &g.x0, &g.y0, &g.c, &prev_obj, &cur))
        return NULL;
    if (low.len != (Py_ssize_t)(g.ni * g.nj * sizeof(double)) || cur.len != (Py_ssize_t)(6 * sizeof(double))
        || g.ni <= 0 || g.nj <= 0 || !(g.c > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "sweep_sample: lowest must be ni * nj float64, a sample two (3,) float64");
        goto fail;
    }
    if (prev_obj != Py_None) {
        if (PyObject_GetBuffer(prev_obj, &prev, PyBUF_SIMPLE) < 0)
            goto fail;
        if (prev.len != (Py_ssize_t)(6 * sizeof(double))) {
            PyErr_SetString(PyExc_ValueError, "sweep_sample: the previous sample must be two (3,) float64");
            PyBuffer_Release(&prev);
            goto fail;
        }
    }
    g.lowest = (double *)low.buf;
    {
        const double *left = (const double *)cur.buf, *right = left + 3;
        if (prev.buf != NULL) {
            const double *pl = (const double *)prev.buf, *pr = pl + 3;
            raster_triangle(&g, pl, pr, right);
            raster_triangle(&g, pl, right, left);
            PyBuffer_Release(&prev);
        }
        raster_edge(&g, left, right);
    }
    PyBuffer_Release(&low);
    PyBuffer_Release(&cur);
    Py_RETURN_NONE;
fail:
    PyBuffer_Release(&low);
    PyBuffer_Release(&cur);
    return NULL;
}

/* TerrainGrid._corners' cell index along one axis, or -1 outside the grid: u is the point's
 * position in cells from the first centre; outside below -0.5 or beyond n - 0.5 (or not finite) */
static Py_ssize_t corner_index(double u, Py_ssize_t n)
{
    double f;
    Py_ssize_t i, top;
    if (!(u >= -0.5 && u <= (double)n - 0.5))
        return -1;
    f = u < 0.0 ? 0.0 : (u > (double)n - 1.0 ? (double)n - 1.0 : u);
    i = (Py_ssize_t)floor(f);
    top = n - 2 > 0 ? n - 2 : 0;
    return i < top ? i : top;
}

/* The least of `best` (NaN: none yet) and the height of the body-frame point (x, y, z), placed
 * in the site by `f` (12 float64, as BodyFrame.to_site in the same order), above the lowest of
 * the four cell centres around it; `best` when it has not all four (with data) around it. */
static double lowest_above(const double *h, Py_ssize_t ni, Py_ssize_t nj, double x0, double y0, double c, const double *f,
                           double x, double y, double z, double best)
{
    double sx = f[0] + x * f[3] + y * f[6] + z * f[9];
    double sy = f[1] + x * f[4] + y * f[7] + z * f[10];
    double sh = f[2] + x * f[5] + y * f[8] + z * f[11];
    Py_ssize_t i0 = corner_index((sx - x0) / c - 0.5, ni), j0, i1, j1;
    double a, b, lowest, above;
    if (i0 < 0)
        return best;
    j0 = corner_index((sy - y0) / c - 0.5, nj);
    if (j0 < 0)
        return best;
    i1 = i0 + 1 < ni - 1 ? i0 + 1 : ni - 1;
    j1 = j0 + 1 < nj - 1 ? j0 + 1 : nj - 1;
    a = h[i0 * nj + j0];
    b = h[i1 * nj + j0];
    lowest = h[i0 * nj + j1];
    above = h[i1 * nj + j1];
    if (isnan(a) || isnan(b) || isnan(lowest) || isnan(above))
        return best;
    a = a < b ? a : b;
    lowest = lowest < above ? lowest : above;
    lowest = a < lowest ? a : lowest;
    above = sh - lowest;
    return (isnan(best) || above < best) ? above : best;
}

static int grid_ok(const Py_buffer *hb, Py_ssize_t ni, Py_ssize_t nj, double c)
{
    return hb->len == (Py_ssize_t)(ni * nj * sizeof(double)) && ni > 0 && nj > 0 && c > 0.0;
}

static PyObject *lowest_clearance(PyObject *self, PyObject *args)
{
    Py_buffer hb, fb, xb, yb, zb;
    Py_ssize_t ni, nj, n, k;
    double x0, y0, c, best = NAN;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nndddy*y*y*y*", &hb, &ni, &nj, &x0, &y0, &c, &fb, &xb, &yb, &zb))
        return NULL;
    n = xb.len / (Py_ssize_t)sizeof(double);
    if (!grid_ok(&hb, ni, nj, c) || fb.len != (Py_ssize_t)(12 * sizeof(double)) || xb.len != n * (Py_ssize_t)sizeof(double)
        || yb.len != xb.len || zb.len != xb.len) {
        PyErr_SetString(PyExc_ValueError, "lowest_clearance: h must be ni * nj float64, the frame 12 float64, "
                                          "x, y and z float64 of one length");
        goto done;
    }
    {
        const double *h = (const double *)hb.buf, *f = (const double *)fb.buf;
        const double *x = (const double *)xb.buf, *y = (const double *)yb.buf, *z = (const double *)zb.buf;
        for (k = 0; k < n; k++)
            best = lowest_above(h, ni, nj, x0, y0, c, f, x[k], y[k], z[k], best);
    }
    PyBuffer_Release(&hb);
    PyBuffer_Release(&fb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&zb);
    return PyFloat_FromDouble(best);
done:
    PyBuffer_Release(&hb);
    PyBuffer_Release(&fb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    PyBuffer_Release(&zb);
    return NULL;
}

/* bucket_clearances(h, ni, nj, x0, y0, cell, poses, l1, l2, l3, a, c, y): per pose 15 float64
 * (the frame's 12 as lowest_clearance takes them, then the boom, arm and bucket angles), the
 * bucket's outline worked out as kinematics._front_many works it out (a12 = t1 + t2, phi =
 * a12 + t3, the arm pin L1 (cos t1, sin t1), the bucket pin L2 (cos a12, sin a12) on, the tip
 * L3 (cos phi, sin phi) on, an outline point tip + (a u - c v) with u = (cos phi, sin phi), v
 * = u turned +90 deg, at y), and lowest_clearance of its points: a list of n floats. */
static PyObject *bucket_clearances(PyObject *self, PyObject *args)
{
    Py_buffer hb, pb, ab, cb, yb;
    Py_ssize_t ni, nj, n, k, j, i;
    double x0, y0, c, l1, l2, l3;
    PyObject *out = NULL;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nndddy*dddy*y*y*", &hb, &ni, &nj, &x0, &y0, &c, &pb, &l1, &l2, &l3, &ab, &cb, &yb))
        return NULL;
    n = pb.len / (Py_ssize_t)(15 * sizeof(double));
    k = ab.len / (Py_ssize_t)sizeof(double);
    if (!grid_ok(&hb, ni, nj, c) || pb.len != n * (Py_ssize_t)(15 * sizeof(double)) || ab.len != k * (Py_ssize_t)sizeof(double)
        || cb.len != ab.len || yb.len != ab.len) {
        PyErr_SetString(PyExc_ValueError, "bucket_clearances: h must be ni * nj float64, 15 float64 per pose, "
                                          "a, c and y float64 of one length");
        goto done;
    }
    out = PyList_New(n);
    if (out == NULL)
        goto done;
    {
        const double *h = (const double *)hb.buf, *a = (const double *)ab.buf, *cc = (const double *)cb.buf;
        const double *y = (const double *)yb.buf;
        for (j = 0; j < n; j++) {
            const double *q = (const double *)pb.buf + 15 * j;
            double t1 = q[12], a12 = t1 + q[13], phi = a12 + q[14];
            double arm_x = l1 * cos(t1), arm_z = l1 * sin(t1);
            double pin_x = arm_x + l2 * cos(a12), pin_z = arm_z + l2 * sin(a12);
            double ux = cos(phi), uz = sin(phi);
            double tip_x = pin_x + l3 * ux, tip_z = pin_z + l3 * uz;
            double best = NAN;
            PyObject *v;
            for (i = 0; i < k; i++)
                best = lowest_above(h, ni, nj, x0, y0, c, q, tip_x + (a[i] * ux - cc[i] * uz), y[i],
                                    tip_z + (a[i] * uz + cc[i] * ux), best);
            v = PyFloat_FromDouble(best);
            if (v == NULL) {
                Py_CLEAR(out);
                goto done;
            }
            PyList_SET_ITEM(out, j, v);
        }
    }
done:
    PyBuffer_Release(&hb);
    PyBuffer_Release(&pb);
    PyBuffer_Release(&ab);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&yb);
    return out;
}

/* The least of v and the running least `c`, NaN once a NaN came in (numpy's min). */
static double nan_least(double c, double v)
{
    if (isnan(c) || isnan(v))
        return NAN;
    return v < c ? v : c;
}

/* min(margin, c0) - nearer, as Python's min() takes it (a NaN c0 leaves the margin). */
static double nearer_than(double margin, double c0, double nearer)
{
    return (c0 < margin ? c0 : margin) - nearer;
}

static PyObject *arc_fence(PyObject *self, PyObject *args)
{
    Py_buffer gb, xb, zb;
    Py_ssize_t rows, nx, j0, k, n, j, p;
    double x0, x_last, step, margin, nearer, need = 0.0;
    long found = -1;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nndddny*y*dd", &gb, &rows, &nx, &x0, &x_last, &step, &j0, &xb, &zb, &margin, &nearer))
        return NULL;
    k = xb.len / (Py_ssize_t)sizeof(double);
    if (gb.len != (Py_ssize_t)(rows * nx * sizeof(double)) || nx < 2 || j0 < 0 || j0 >= rows
        || xb.len != k * (Py_ssize_t)sizeof(double) || zb.len != xb.len || k < 1) {
        PyErr_SetString(PyExc_ValueError, "arc_fence: ground must be rows * nx float64 (nx >= 2, 0 <= j0 < rows), "
                                          "ox and oz float64 of one length");
        PyBuffer_Release(&gb);
        PyBuffer_Release(&xb);
        PyBuffer_Release(&zb);
        return NULL;
    }
    {
        const double *g = (const double *)gb.buf, *ox = (const double *)xb.buf, *oz = (const double *)zb.buf;
        n = rows - j0;
        for (j = 0; j < n; j++) {
            const double *r = g + (j0 + j) * nx;
            double c = INFINITY;
            for (p = 0; p < k; p++) {
                double f = (ox[p] - x0) / step, w, term;
                Py_ssize_t i;
                if (!(ox[p] >= x0 && ox[p] <= x_last)) { /* beyond the table (or NaN): no ground */
                    c = nan_least(c, oz[p] + INFINITY);
                    continue;
                }
                if (f < 0.0)
                    f = 0.0;
                else if (f > (double)nx - 1.0)
                    f = (double)nx - 1.0;
                i = (Py_ssize_t)floor(f);
                if (i > nx - 2)
                    i = nx - 2;
                w = f - (double)i;
                term = oz[p] - (r[i] * (1.0 - w) + r[i + 1] * w);
                c = nan_least(c, term);
            }
            if (j == 0) {
                /* need = min(margin, max(c0, 0)) - nearer, Python's max keeping a NaN c0 */
                need = nearer_than(margin, (0.0 > c) ? 0.0 : c, nearer);
            }
            if (c < need) {
                found = (long)j;
                break;
            }
        }
    }
    PyBuffer_Release(&gb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&zb);
    return PyLong_FromLong(found);
}

/* numpy.interp(x, xs, fs, left=-inf, right=-inf) for one x, its arithmetic as numpy's. */
static double interp_as_numpy(double x, const double *xs, const double *fs, Py_ssize_t n)
{
    Py_ssize_t lo = 0, hi = n - 1, mid;
    double slope, r;
    if (isnan(x))
        return x;
    if (x < xs[0])
        return -INFINITY;
    if (x > xs[n - 1])
        return -INFINITY;
    if (x == xs[n - 1])
        return fs[n - 1];
    /* the j with xs[j] <= x < xs[j + 1] */
    while (hi - lo > 1) {
        mid = lo + (hi - lo) / 2;
        if (xs[mid] <= x)
            lo = mid;
        else
            hi = mid;
    }
    if (x == xs[lo]) /* on a node: its value, as numpy gives it (no -inf * 0 from an empty neighbour) */
        return fs[lo];
    slope = (fs[lo + 1] - fs[lo]) / (xs[lo + 1] - xs[lo]);
    r = slope * (x - xs[lo]) + fs[lo];
    if (isnan(r)) {
        r = slope * (x - xs[lo + 1]) + fs[lo + 1];
        if (isnan(r) && fs[lo] == fs[lo + 1])
            r = fs[lo];
    }
    return r;
}

static PyObject *arc_plan_until(PyObject *self, PyObject *args)
{
    Py_buffer rb, sb, xb, zb;
    Py_ssize_t nx, n, k, i, p;
    double margin, nearer, need = 0.0;
    long found = -1;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nndd", &rb, &sb, &xb, &zb, &n, &k, &margin, &nearer))
        return NULL;
    nx = rb.len / (Py_ssize_t)sizeof(double);
    if (sb.len != rb.len || nx < 2 || n < 1 || k < 1 || xb.len != (Py_ssize_t)(n * k * sizeof(double)) || zb.len != xb.len) {
        PyErr_SetString(PyExc_ValueError, "arc_plan_until: row and xs float64 of one length (>= 2), ox and oz n * k float64");
        goto done;
    }
    {
        const double *row = (const double *)rb.buf, *xs = (const double *)sb.buf;
        const double *ox = (const double *)xb.buf, *oz = (const double *)zb.buf;
        for (i = 0; i < n; i++) {
            double c = INFINITY;
            for (p = 0; p < k; p++)
                c = nan_least(c, oz[i * k + p] - interp_as_numpy(ox[i * k + p], xs, row, nx));
            if (i == 0)
                need = nearer_than(margin, c, nearer);
            if (c < need) {
                found = (long)i;
                break;
            }
        }
    }
done:
    PyBuffer_Release(&rb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&zb);
    if (PyErr_Occurred())
        return NULL;
    return PyLong_FromLong(found);
}

static PyMethodDef methods[] = {
    {"clearances", clearances, METH_VARARGS, "Signed distances of groups of local points to a patch of a TIN."},
    {"pose_clearances", pose_clearances, METH_VARARGS, "Signed distances of the bucket at body-frame poses to a patch of a TIN."},
    {"sweep_sample", sweep_sample, METH_VARARGS, "One sample of the cutting edge rastered into the lowest heights per cell."},
    {"lowest_clearance", lowest_clearance, METH_VARARGS, "The least height of body-frame points above the lowest ground around each."},
    {"bucket_clearances", bucket_clearances, METH_VARARGS, "lowest_clearance of the bucket's outline at joint-angle poses."},
    {"arc_fence", arc_fence, METH_VARARGS, "The first swing angle's row where the bucket held as it is comes nearer the ground."},
    {"arc_plan_until", arc_plan_until, METH_VARARGS, "The first plan sample whose bucket comes nearer the ground still to come under the swing."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", NULL, -1, methods};

PyMODINIT_FUNC PyInit__native(void)
{
    return PyModule_Create(&module);
}
