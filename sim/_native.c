/* The simulated plant's physics step in C: ExcavatorPlant.step (sim/plant.py) with what it
 * calls, the spools' step, demand, FrontWeights.torques and SwingDrive.step_rate
 * (sim/hydraulics.py), CylinderLinkage.lever_m (sim/linkage.py), the soil force with
 * SoilModel.resistance_n (sim/soil.py) and Terrain.height and ceiling (sim/terrain.py). The
 * Python code is the reference and the fallback where this module is not built: the same
 * arithmetic in the same order, built with -ffp-contract=off so that no multiply-add is
 * fused, and CPython's own math.hypot, math.atan2 and math.remainder and float floor
 * division (they are not the C library's), so that both give the same floats to the bit.
 *
 * Core(plant): made by ExcavatorPlant.__init__ from the plant it steps. It takes the plant's
 * fixed parts once (figures, cylinders, linkage tables, link masses, geometry, placement,
 * soil table, the terrain's origin and cell) and keeps the spools' delay lines.
 *
 * Core.run(commands, n): n physics steps with the valve outputs `commands` (a dict, joint
 * name -> -1..1, 0 where missing). It first takes from the plant's Python objects whatever
 * the Python step would read there (the joint angles, the spools' positions, the stuck
 * commands, the swing's rate and pressure, the functions' pressures, the cut depth, the
 * clock and step count, the payload and its inertia, the bucket's content, the terrain's
 * ceiling and its arrays), so that a value Python changed between calls counts, and it writes
 * everything the plant's readers see back onto them (joints, spools, function states, swing
 * drive, the plant's own figures) before every carve step, whose earthwork
 * (ExcavatorPlant._earthwork) it calls in Python, and at its end.
 *
 * hypot(x, y): math.hypot as this module computes it, for the tests.
 *
 * Errors are Python's: a division by zero, a cosine of infinity, a square root of a negative
 * number, an integer of NaN raise what the Python step raises.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <structmember.h>

#define N_RAKE_MAX 64

/* -- CPython's float functions ------------------------------------------------------- */

static int domain_error(void)
{
    PyErr_SetString(PyExc_ValueError, "math domain error");
    return -1;
}

static int divide(double a, double b, double *out)
{
    if (b == 0.0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
        return -1;
    }
    *out = a / b;
    return 0;
}

static int py_cos(double x, double *out)
{
    if (isinf(x))
        return domain_error();
    *out = cos(x);
    return 0;
}

static int py_sin(double x, double *out)
{
    if (isinf(x))
        return domain_error();
    *out = sin(x);
    return 0;
}

static int py_sqrt(double x, double *out)
{
    if (x < 0.0)
        return domain_error();
    *out = sqrt(x);
    return 0;
}

/* int(x) of a float is defined for finite x only */
static int integral(double x)
{
    if (isnan(x)) {
        PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
        return -1;
    }
    if (isinf(x)) {
        PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
        return -1;
    }
    return 0;
}

/* math.remainder (CPython's m_remainder, exact) */
static int py_remainder(double x, double y, double *out)
{
    if (isfinite(x) && isfinite(y)) {
        double absx, absy, c, m, r;
        if (y == 0.0)
            return domain_error();
        absx = fabs(x);
        absy = fabs(y);
        m = fmod(absx, absy);
        c = absy - m;
        if (m < c)
            r = m;
        else if (m > c)
            r = -c;
        else
            r = m - 2.0 * fmod(0.5 * (absx - m), absy);
        *out = copysign(1.0, x) * r;
        return 0;
    }
    if (isnan(x)) {
        *out = x;
        return 0;
    }
    if (isnan(y)) {
        *out = y;
        return 0;
    }
    if (isinf(x))
        return domain_error();
    *out = x;
    return 0;
}

/* math.atan2 (CPython's m_atan2) */
static double py_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return NAN;
    if (isinf(y)) {
        if (isinf(x))
            return copysign(copysign(1.0, x) == 1.0 ? 0.25 * M_PI : 0.75 * M_PI, y);
        return copysign(0.5 * M_PI, y);
    }
    if (isinf(x) || y == 0.0)
        return copysign(1.0, x) == 1.0 ? copysign(0.0, y) : copysign(M_PI, y);
    return atan2(y, x);
}

/* math.hypot of two floats: CPython's vector_norm, as the running version computes it */
static double vector_norm2(double a, double b, double max)
{
    double vec[2] = {a, b};
    double x, h, scale, csum = 1.0, frac1 = 0.0, frac2 = 0.0;
    int max_e, i;

    frexp(max, &max_e);
    if (max_e < -1023)
        return DBL_MIN * vector_norm2(a / DBL_MIN, b / DBL_MIN, max / DBL_MIN);
    scale = ldexp(1.0, -max_e);
#if PY_VERSION_HEX >= 0x030C0000
    /* 3.12 on: an exact square (fma) and a fast two-sum, two accumulators */
    for (i = 0; i < 2; i++) {
        double hi, lo, z;
        x = vec[i] * scale;
        hi = x * x;
        lo = fma(x, x, -hi);
        z = csum + hi;
        frac2 += hi - (z - csum);
        csum = z;
        frac1 += lo;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2));
    {
        double hi = -h * h, lo = fma(-h, h, -hi), z = csum + hi;
        frac2 += hi - (z - csum);
        csum = z;
        frac1 += lo;
    }
    x = csum - 1.0 + (frac1 + frac2);
    h += x / (2.0 * h);
    return h / scale;
#else
    /* 3.10 and 3.11: Veltkamp-Dekker splitting, three accumulators */
    {
        const double T27 = 134217729.0;
        double t, hi, lo, oldcsum, frac3 = 0.0;
        for (i = 0; i < 2; i++) {
            x = vec[i] * scale;
            t = x * T27;
            hi = t - (t - x);
            lo = x - hi;
            x = hi * hi;
            oldcsum = csum;
            csum += x;
            frac1 += (oldcsum - csum) + x;
            x = 2.0 * hi * lo;
            oldcsum = csum;
            csum += x;
            frac2 += (oldcsum - csum) + x;
            frac3 += lo * lo;
        }
        h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
        x = h;
        t = x * T27;
        hi = t - (t - x);
        lo = x - hi;
        x = -hi * hi;
        oldcsum = csum;
        csum += x;
        frac1 += (oldcsum - csum) + x;
        x = -2.0 * hi * lo;
        oldcsum = csum;
        csum += x;
        frac2 += (oldcsum - csum) + x;
        x = -lo * lo;
        oldcsum = csum;
        csum += x;
        frac3 += (oldcsum - csum) + x;
        x = csum - 1.0 + (frac1 + frac2 + frac3);
        return (h + x / (2.0 * h)) / scale;
    }
#endif
}

static double py_hypot(double a, double b)
{
    double max = 0.0;
    a = fabs(a);
    b = fabs(b);
    if (a > max)
        max = a;
    if (b > max)
        max = b;
    if (isinf(max))
        return max;
    if (isnan(a) || isnan(b))
        return NAN;
    if (max == 0.0)
        return max;
    return vector_norm2(a, b, max);
}

/* x // y of two floats (CPython's _float_div_mod), y nonzero */
static double py_floordiv(double vx, double wx)
{
    double div, floordiv, mod = fmod(vx, wx);
    div = (vx - mod) / wx;
    if (mod) {
        if ((wx < 0) != (mod < 0))
            div -= 1.0;
    }
    if (div) {
        floordiv = floor(div);
        if (div - floordiv > 0.5)
            floordiv += 1.0;
    }
    else
        floordiv = copysign(0.0, vx / wx);
    return floordiv;
}

/* round(x) of a float (half to even), as an integer-valued double */
static double py_round(double x)
{
    double rounded = round(x);
    if (fabs(x - rounded) == 0.5)
        rounded = 2.0 * round(x / 2.0);
    return rounded;
}

/* -- the core -------------------------------------------------------------------------- */

enum { BOOM, ARM, BUCKET, SWING, N_AXES };

typedef struct {
    double angle, rate, min_rad, max_rad;
    double deadband, alpha, position;
    double *delay; /* the transport delay's ring, oldest at delay_head */
    Py_ssize_t delay_n, delay_head;
    int stuck_set;
    double stuck;
} Axis;

typedef struct {
    double a_bore, a_rod, max_rate;
    double lk_min, lk_step;
    Py_ssize_t lk_n;
    double *slopes;
    double inlet, outlet, flow;
    int stalled;
} Cyl;

typedef struct {
    int d;
    double q, p_in, overrun, lever, a_in;
} Plan;

typedef struct { double n_gamma, n_c, n_q, n_ca; } Factors;

/* One attribute of a Python object that the core reads or writes on every call: the storage
 * of a __slots__ member, an entry of the instance's __dict__ (an attribute no data descriptor
 * of its class handles), or else through the attribute protocol. */
typedef struct {
    PyObject *obj, *name, *dict;
    Py_ssize_t offset; /* > 0: the slot's offset in obj */
} Field;

/* The plant's attributes the core shares with Python: per joint (boom, arm, bucket, swing)
 * its angle and rate, its spool's position and the stuck command of what holds the spool (the
 * function or the swing drive); per front function its state's flow, stall and pressures. */
enum {
    F_ANGLE = 0, F_RATE = F_ANGLE + N_AXES, F_POSITION = F_RATE + N_AXES, F_STUCK = F_POSITION + N_AXES,
    F_FLOW = F_STUCK + N_AXES, F_STALLED = F_FLOW + 3, F_INLET = F_STALLED + 3, F_OUTLET = F_INLET + 3,
    F_SWING_RATE = F_OUTLET + 3, F_SWING_PRESSURE, F_PUMP_FACTOR, F_PUMP_POWER, F_SOIL_FORCE, F_CUT_DEPTH, F_T_S,
    F_STEPS, F_PAYLOAD, F_EXTRA_INERTIA, F_BUCKET, F_CEILING_BOUND, F_MAX_HEIGHT, F_HEIGHTS, F_CEILING, N_FIELDS
};

typedef struct {
    PyObject_HEAD
    PyObject *plant, *terrain;
    Field fields[N_FIELDS];
    Axis ax[N_AXES];
    Cyl cyl[3];
    double dt;
    /* figures */
    double pump_max_flow, available_w, relief, swing_relief, ls_margin, overrun_max, overrun_ref;
    double swing_torque, swing_inertia, swing_flow, swing_max_rate;
    /* the front's weights (FrontWeights) */
    double w_l1, w_l2, boom_com, arm_com, bucket_com, payload_com, m_boom, m_arm, m_bucket, g;
    /* the machine's links, the placement */
    double l1, l2, l3, bucket_width;
    double px, py, ph, heading, foot_forward, foot_height;
    int soil_on, carves;
    long long carve_every;
    /* soil */
    Factors table[N_RAKE_MAX];
    Py_ssize_t table_n;
    double unit_weight, cohesion, adhesion, soil_width, rake_min, rake_max, rake_step, bottom_offset;
    /* terrain: the height grid and the block ceiling (numpy float64) */
    PyObject *heights_obj, *ceiling_obj;
    Py_buffer heights, ceiling;
    double x0, y0, cell, block, ceiling_bound, max_height;
    Py_ssize_t nx, ny, nbx, nby;
    /* state */
    double swing_rate, swing_pressure, payload, extra_inertia, bucket_m3;
    double pump_factor, pump_power, soil_force, cut_depth, t_s;
    long long steps;
} Core;

static PyObject *S_earthwork, *S_get, *S_names[N_AXES];

static int get_double(PyObject *obj, const char *name, double *out)
{
    PyObject *v = PyObject_GetAttrString(obj, name);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_double_path(PyObject *obj, const char *outer, const char *name, double *out)
{
    PyObject *o = PyObject_GetAttrString(obj, outer);
    int r;
    if (o == NULL)
        return -1;
    r = get_double(o, name, out);
    Py_DECREF(o);
    return r;
}

static int field_bind(Field *f, PyObject *obj, const char *name)
{
    PyTypeObject *type = Py_TYPE(obj);
    PyObject *descr;
    f->name = PyUnicode_InternFromString(name);
    if (f->name == NULL)
        return -1;
    Py_INCREF(obj);
    f->obj = obj;
    descr = _PyType_Lookup(type, f->name);
    if (descr != NULL && Py_IS_TYPE(descr, &PyMemberDescr_Type)) {
        PyMemberDef *m = ((PyMemberDescrObject *)descr)->d_member;
        if (m->type == T_OBJECT_EX && !(m->flags & READONLY) && m->offset > 0)
            f->offset = m->offset;
        return 0;
    }
    if (descr != NULL && Py_TYPE(descr)->tp_descr_set != NULL)
        return 0;
    if (type->tp_getattro == PyObject_GenericGetAttr && type->tp_setattro == PyObject_GenericSetAttr &&
        (type->tp_dictoffset != 0 || (type->tp_flags & Py_TPFLAGS_MANAGED_DICT))) {
        f->dict = PyObject_GenericGetDict(obj, NULL);
        if (f->dict == NULL)
            return -1;
    }
    return 0;
}

static void field_clear(Field *f)
{
    Py_CLEAR(f->obj);
    Py_CLEAR(f->name);
    Py_CLEAR(f->dict);
}

/* the field's value, a borrowed reference where it is stored (NULL where it must be got) */
static PyObject *field_peek(const Field *f)
{
    if (f->offset > 0)
        return *(PyObject **)((char *)f->obj + f->offset);
    if (f->dict != NULL)
        return PyDict_GetItemWithError(f->dict, f->name);
    return NULL;
}

/* the field's value, a new reference */
static PyObject *field_get(const Field *f)
{
    PyObject *v = field_peek(f);
    if (v != NULL) {
        Py_INCREF(v);
        return v;
    }
    if (PyErr_Occurred())
        return NULL;
    return PyObject_GetAttr(f->obj, f->name);
}

static int field_read(const Field *f, double *out)
{
    PyObject *v = field_peek(f);
    if (v != NULL && PyFloat_CheckExact(v)) {
        *out = PyFloat_AS_DOUBLE(v);
        return 0;
    }
    v = field_get(f);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int field_set(const Field *f, PyObject *v)
{
    if (f->offset > 0) {
        PyObject **slot = (PyObject **)((char *)f->obj + f->offset);
        PyObject *old = *slot;
        Py_INCREF(v);
        *slot = v;
        Py_XDECREF(old);
        return 0;
    }
    if (f->dict != NULL)
        return PyDict_SetItem(f->dict, f->name, v);
    return PyObject_SetAttr(f->obj, f->name, v);
}

/* a float onto the field; nothing where it holds these very bits already */
static int field_write(const Field *f, double value)
{
    PyObject *v = field_peek(f);
    int r;
    if (v != NULL && PyFloat_CheckExact(v)) {
        double held = PyFloat_AS_DOUBLE(v);
        if (memcmp(&held, &value, sizeof(double)) == 0)
            return 0;
    }
    else if (v == NULL && PyErr_Occurred())
        return -1;
    v = PyFloat_FromDouble(value);
    if (v == NULL)
        return -1;
    r = field_set(f, v);
    Py_DECREF(v);
    return r;
}

static int grid_buffer(PyObject *array, Py_buffer *view, const char *what)
{
    if (PyObject_GetBuffer(array, view, PyBUF_STRIDED_RO | PyBUF_FORMAT) < 0)
        return -1;
    if (view->ndim != 2 || view->itemsize != sizeof(double) || strcmp(view->format, "d") != 0) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "sim._native: the terrain's %s must be a 2-D float64 array", what);
        return -1;
    }
    return 0;
}

/* A grid the terrain holds, read again when its array was replaced: 1 when it was (the view
 * and the object now the new one's), 0 when it is the same, -1 on an error. */
static int grid_in(const Field *f, PyObject **obj, Py_buffer *view, const char *what)
{
    PyObject *a = field_get(f);
    if (a == NULL)
        return -1;
    if (a == *obj) {
        Py_DECREF(a);
        return 0;
    }
    if (*obj != NULL) {
        PyBuffer_Release(view);
        Py_CLEAR(*obj);
    }
    if (grid_buffer(a, view, what) < 0) {
        Py_DECREF(a);
        return -1;
    }
    *obj = a;
    return 1;
}

/* The terrain's parts that change: its ceiling's bound and the highest ground, and its arrays
 * when they were replaced (refresh_ceiling makes a new ceiling). */
static int terrain_in(Core *c)
{
    int changed;
    if (field_read(&c->fields[F_CEILING_BOUND], &c->ceiling_bound) < 0 ||
        field_read(&c->fields[F_MAX_HEIGHT], &c->max_height) < 0)
        return -1;
    changed = grid_in(&c->fields[F_HEIGHTS], &c->heights_obj, &c->heights, "heights_m");
    if (changed < 0)
        return -1;
    if (changed) {
        c->nx = c->heights.shape[0];
        c->ny = c->heights.shape[1];
    }
    changed = grid_in(&c->fields[F_CEILING], &c->ceiling_obj, &c->ceiling, "ceiling");
    if (changed < 0)
        return -1;
    if (changed) {
        c->nbx = c->ceiling.shape[0];
        c->nby = c->ceiling.shape[1];
        if (get_double(c->terrain, "_block_m", &c->block) < 0)
            return -1;
    }
    return 0;
}

/* What Python may have changed since the last call: everything the Python step reads or
 * leaves as it was (not the figures it always sets before it reads them). */
static int sync_in(Core *c)
{
    Field *f = c->fields;
    PyObject *steps;
    int i;
    for (i = 0; i < N_AXES; i++) {
        Axis *a = &c->ax[i];
        PyObject *s;
        if (field_read(&f[F_ANGLE + i], &a->angle) < 0 || field_read(&f[F_POSITION + i], &a->position) < 0)
            return -1;
        s = field_get(&f[F_STUCK + i]);
        if (s == NULL)
            return -1;
        a->stuck_set = s != Py_None;
        if (a->stuck_set) {
            a->stuck = PyFloat_AsDouble(s);
            if (a->stuck == -1.0 && PyErr_Occurred()) {
                Py_DECREF(s);
                return -1;
            }
        }
        Py_DECREF(s);
    }
    for (i = 0; i < 3; i++)
        if (field_read(&f[F_INLET + i], &c->cyl[i].inlet) < 0 || field_read(&f[F_OUTLET + i], &c->cyl[i].outlet) < 0)
            return -1;
    if (field_read(&f[F_RATE + SWING], &c->ax[SWING].rate) < 0 || field_read(&f[F_SWING_RATE], &c->swing_rate) < 0 ||
        field_read(&f[F_SWING_PRESSURE], &c->swing_pressure) < 0 || field_read(&f[F_CUT_DEPTH], &c->cut_depth) < 0 ||
        field_read(&f[F_T_S], &c->t_s) < 0 || field_read(&f[F_PAYLOAD], &c->payload) < 0 ||
        field_read(&f[F_EXTRA_INERTIA], &c->extra_inertia) < 0 || field_read(&f[F_BUCKET], &c->bucket_m3) < 0)
        return -1;
    steps = field_get(&f[F_STEPS]);
    if (steps == NULL)
        return -1;
    c->steps = PyLong_AsLongLong(steps);
    Py_DECREF(steps);
    if (c->steps == -1 && PyErr_Occurred())
        return -1;
    return c->terrain != NULL ? terrain_in(c) : 0;
}

/* Everything the plant's readers see, onto its Python objects. */
static int sync_out(Core *c)
{
    Field *f = c->fields;
    PyObject *steps;
    int i;
    for (i = 0; i < N_AXES; i++) {
        Axis *a = &c->ax[i];
        if (field_write(&f[F_ANGLE + i], a->angle) < 0 || field_write(&f[F_RATE + i], a->rate) < 0 ||
            field_write(&f[F_POSITION + i], a->position) < 0)
            return -1;
    }
    for (i = 0; i < 3; i++) {
        Cyl *y = &c->cyl[i];
        if (field_write(&f[F_FLOW + i], y->flow) < 0 ||
            field_set(&f[F_STALLED + i], y->stalled ? Py_True : Py_False) < 0 ||
            field_write(&f[F_INLET + i], y->inlet) < 0 || field_write(&f[F_OUTLET + i], y->outlet) < 0)
            return -1;
    }
    if (field_write(&f[F_SWING_RATE], c->swing_rate) < 0 || field_write(&f[F_SWING_PRESSURE], c->swing_pressure) < 0 ||
        field_write(&f[F_PUMP_FACTOR], c->pump_factor) < 0 || field_write(&f[F_PUMP_POWER], c->pump_power) < 0 ||
        field_write(&f[F_SOIL_FORCE], c->soil_force) < 0 || field_write(&f[F_CUT_DEPTH], c->cut_depth) < 0 ||
        field_write(&f[F_T_S], c->t_s) < 0)
        return -1;
    steps = PyLong_FromLongLong(c->steps);
    if (steps == NULL)
        return -1;
    i = field_set(&f[F_STEPS], steps);
    Py_DECREF(steps);
    return i;
}

/* Spool.step */
static int spool_step(Axis *a, double command, double *share)
{
    double position, magnitude, s;
    command = command < -1.0 ? -1.0 : command > 1.0 ? 1.0 : command;
    if (a->delay_n > 0) {
        double delayed = a->delay[a->delay_head];
        a->delay[a->delay_head] = command;
        a->delay_head = (a->delay_head + 1) % a->delay_n;
        command = delayed;
    }
    position = a->position;
    position = position + (command - position) * a->alpha;
    a->position = position;
    magnitude = position >= 0.0 ? position : -position;
    if (magnitude <= a->deadband) {
        *share = 0.0;
        return 0;
    }
    if (divide(magnitude - a->deadband, 1.0 - a->deadband, &s) < 0)
        return -1;
    if (s > 1.0)
        s = 1.0;
    *share = position > 0.0 ? s : -s;
    return 0;
}

/* CylinderLinkage.lever_m */
static int lever_m(const Cyl *f, double theta, double *out)
{
    double u, kf;
    Py_ssize_t k;
    if (divide(theta - f->lk_min, f->lk_step, &u) < 0)
        return -1;
    u = u - 0.5;
    kf = floor(u);
    if (integral(kf) < 0)
        return -1;
    if (kf < 0.0)
        k = 0;
    else if (kf > (double)(f->lk_n - 3))
        k = f->lk_n - 3;
    else
        k = (Py_ssize_t)kf;
    *out = f->slopes[k] + (u - (double)k) * (f->slopes[k + 1] - f->slopes[k]);
    return 0;
}

/* demand (sim/hydraulics.py) */
static int demand(const Core *c, Cyl *f, double share, double theta, double torque, Plan *p)
{
    double lever, a_in, a_out, abs_lever, resisting, p_in, p_out, overrun, margin, comp;
    if (share == 0.0) {
        p->d = 0;
        p->q = 0.0;
        p->p_in = 0.0;
        p->overrun = 1.0;
        p->lever = 0.0;
        p->a_in = 0.0;
        return 0;
    }
    p->d = share > 0.0 ? 1 : -1;
    if (lever_m(f, theta, &lever) < 0)
        return -1;
    if ((double)p->d * lever > 0.0) {
        a_in = f->a_bore;
        a_out = f->a_rod;
    }
    else {
        a_in = f->a_rod;
        a_out = f->a_bore;
    }
    abs_lever = fabs(lever);
    if (divide((double)(-p->d) * torque, abs_lever, &resisting) < 0)
        return -1;
    if (resisting >= 0.0) {
        if (divide(resisting, a_in, &p_in) < 0)
            return -1;
        p_out = 0.0;
        overrun = 1.0;
    }
    else {
        double ratio;
        if (divide(-resisting, a_out, &p_out) < 0)
            return -1;
        p_in = 0.0;
        if (divide(p_out, c->overrun_ref, &ratio) < 0 || py_sqrt(1.0 + ratio, &overrun) < 0)
            return -1;
        if (c->overrun_max < overrun)
            overrun = c->overrun_max;
    }
    f->inlet = p_in < c->relief ? p_in : c->relief;
    f->outlet = p_out < c->relief ? p_out : c->relief;
    if (divide(c->relief - p_in, c->ls_margin, &margin) < 0)
        return -1;
    comp = margin >= 1.0 ? 1.0 : (margin > 0.0 ? margin : 0.0);
    p->q = fabs(share) * f->max_rate * abs_lever * a_in * comp;
    p->p_in = p_in;
    p->overrun = overrun;
    p->lever = lever;
    p->a_in = a_in;
    return 0;
}

/* Terrain.height */
static int height(const Core *c, double x, double y, double *out)
{
    double u, v;
    if (divide(x - c->x0, c->cell, &u) < 0 || divide(y - c->y0, c->cell, &v) < 0)
        return -1;
    u = trunc(u);
    v = trunc(v);
    if (integral(u) < 0 || integral(v) < 0)
        return -1;
    if (u >= 0.0 && u < (double)c->nx && v >= 0.0 && v < (double)c->ny && x >= c->x0 && y >= c->y0)
        *out = *(const double *)((const char *)c->heights.buf + (Py_ssize_t)u * c->heights.strides[0] +
                                 (Py_ssize_t)v * c->heights.strides[1]);
    else
        *out = -INFINITY;
    return 0;
}

/* Terrain.ceiling */
static int ceiling(const Core *c, double x, double y, double *out)
{
    double bi, bj;
    if (c->block == 0.0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "float floor division by zero");
        return -1;
    }
    bi = py_floordiv(x - c->x0, c->block);
    bj = py_floordiv(y - c->y0, c->block);
    if (integral(bi) < 0 || integral(bj) < 0)
        return -1;
    if (bi >= 0.0 && bi < (double)c->nbx && bj >= 0.0 && bj < (double)c->nby)
        *out = *(const double *)((const char *)c->ceiling.buf + (Py_ssize_t)bi * c->ceiling.strides[0] +
                                 (Py_ssize_t)bj * c->ceiling.strides[1]);
    else
        *out = c->max_height;
    return 0;
}

/* ExcavatorPlant._soil_force */
static int soil_force(Core *c, double x, double z, double X, double Y, double H, double phi, double c1, double s1,
                      double c3, double s3, double cos_az, double sin_az, double share_b, double share_a,
                      double share_k, double *fx, double *fz)
{
    double ground, w1, w2, w3, vx, vz, speed, ux, uz, ax, ay, ground_ahead, depth, plate, rake, heap, surcharge,
        force, deg, index;
    Py_ssize_t k;
    const Factors *f;
    *fx = *fz = 0.0;
    if (height(c, X, Y, &ground) < 0)
        return -1;
    w1 = share_b * c->cyl[BOOM].max_rate;
    w2 = share_a * c->cyl[ARM].max_rate;
    w3 = share_k * c->cyl[BUCKET].max_rate;
    vx = -z * w1 - (z - c->l1 * s1) * w2 - c->l3 * s3 * w3;
    vz = x * w1 + (x - c->l1 * c1) * w2 + c->l3 * c3 * w3;
    speed = py_hypot(vx, vz);
    if (speed < 1e-6) {
        double d = ground - H;
        c->cut_depth = 0.0 > d ? 0.0 : d;
        return 0;
    }
    if (divide(vx, speed, &ux) < 0 || divide(vz, speed, &uz) < 0)
        return -1;
    /* the ground 10 cm ahead along the motion (_to_site) */
    {
        double r = c->foot_forward + (x + 0.10 * ux);
        ax = c->px + r * cos_az;
        ay = c->py + r * sin_az;
    }
    if (height(c, ax, ay, &ground_ahead) < 0)
        return -1;
    depth = (ground_ahead > ground ? ground_ahead : ground) - H;
    c->cut_depth = depth > 0.0 ? depth : 0.0;
    if (depth <= 0.0)
        return 0;
    plate = phi + M_PI - c->bottom_offset;
    if (py_remainder(plate - py_atan2(uz, ux) - M_PI, M_PI, &rake) < 0)
        return -1;
    rake = fabs(rake);
    if (divide(c->bucket_m3, c->bucket_width * c->l3, &heap) < 0)
        return -1;
    surcharge = c->unit_weight * (1.0 < heap ? 1.0 : heap);
    /* SoilModel.factors and resistance_n */
    deg = rake * (180.0 / M_PI);
    deg = c->rake_min > deg ? c->rake_min : deg;
    deg = c->rake_max < deg ? c->rake_max : deg;
    if (divide(deg - c->rake_min, c->rake_step, &index) < 0)
        return -1;
    index = py_round(index);
    if (integral(index) < 0)
        return -1;
    k = (Py_ssize_t)index;
    if (index < 0.0 || k >= c->table_n) {
        PyErr_SetString(PyExc_IndexError, "list index out of range");
        return -1;
    }
    f = &c->table[k];
    force = c->soil_width * (c->unit_weight * depth * depth * f->n_gamma + c->cohesion * depth * f->n_c +
                             surcharge * depth * f->n_q + c->adhesion * depth * f->n_ca);
    c->soil_force = force;
    *fx = -force * ux;
    *fz = -force * uz;
    return 0;
}

/* ExcavatorPlant.step, with `command` the valve outputs */
static int step(Core *c, const double command[N_AXES])
{
    const double dt = c->dt;
    Axis *jb = &c->ax[BOOM], *ja = &c->ax[ARM], *jk = &c->ax[BUCKET], *sw = &c->ax[SWING];
    double share[N_AXES];
    double t1, t2, t3, a12, phi, c1, c12, c3, tau[3];
    double total_q, power_w, swing_q, factor, margin, rate, angle;
    Plan plan[3];
    int i;

    for (i = 0; i < N_AXES; i++) {
        Axis *a = &c->ax[i];
        if (spool_step(a, a->stuck_set ? a->stuck : command[i], &share[i]) < 0)
            return -1;
    }
    t1 = jb->angle;
    t2 = ja->angle;
    t3 = jk->angle;
    a12 = t1 + t2;
    phi = a12 + t3;
    if (py_cos(t1, &c1) < 0 || py_cos(a12, &c12) < 0 || py_cos(phi, &c3) < 0)
        return -1;
    /* FrontWeights.torques */
    {
        double x1 = c->w_l1 * c1;
        double x2 = x1 + c->w_l2 * c12;
        double xb = c->boom_com * c1;
        double xa = x1 + c->arm_com * c12;
        double xk = x2 + c->bucket_com * c3;
        double xp = x2 + c->payload_com * c3;
        double p = c->payload;
        tau[BUCKET] = -c->g * (c->m_bucket * (xk - x2) + p * (xp - x2));
        tau[ARM] = -c->g * (c->m_arm * (xa - x1) + c->m_bucket * (xk - x1) + p * (xp - x1));
        tau[BOOM] = -c->g * (c->m_boom * xb + c->m_arm * xa + c->m_bucket * xk + p * xp);
    }
    c->soil_force = 0.0;
    if (c->soil_on) {
        double s1, s12, s3, z1, z2, z, H, x1 = 0.0, x2 = 0.0, x = 0.0, X = 0.0, Y = 0.0, cos_az = 0.0, sin_az = 0.0;
        int below = 0;
        if (py_sin(t1, &s1) < 0 || py_sin(a12, &s12) < 0 || py_sin(phi, &s3) < 0)
            return -1;
        z1 = c->l1 * s1;
        z2 = z1 + c->l2 * s12;
        z = z2 + c->l3 * s3;
        H = c->ph + c->foot_height + z;
        if (H < c->ceiling_bound + 0.05) {
            double r, top;
            x1 = c->l1 * c1;
            x2 = x1 + c->l2 * c12;
            x = x2 + c->l3 * c3;
            if (py_cos(c->heading - sw->angle, &cos_az) < 0 || py_sin(c->heading - sw->angle, &sin_az) < 0)
                return -1;
            r = c->foot_forward + x;
            X = c->px + r * cos_az;
            Y = c->py + r * sin_az;
            H = c->ph + c->foot_height + z;
            if (ceiling(c, X, Y, &top) < 0)
                return -1;
            below = H < top + 0.05;
        }
        if (below) {
            double fx, fz;
            if (soil_force(c, x, z, X, Y, H, phi, c1, s1, c3, s3, cos_az, sin_az, share[BOOM], share[ARM],
                           share[BUCKET], &fx, &fz) < 0)
                return -1;
            if (fx != 0.0 || fz != 0.0) {
                /* tip_force_torques_at */
                tau[BOOM] += -fx * z + fz * x;
                tau[ARM] += -fx * (z - z1) + fz * (x - x1);
                tau[BUCKET] += -fx * (z - z2) + fz * (x - x2);
            }
        }
        else
            c->cut_depth = 0.0;
    }
    if (demand(c, &c->cyl[BOOM], share[BOOM], t1, tau[BOOM], &plan[BOOM]) < 0 ||
        demand(c, &c->cyl[ARM], share[ARM], t2, tau[ARM], &plan[ARM]) < 0 ||
        demand(c, &c->cyl[BUCKET], share[BUCKET], t3, tau[BUCKET], &plan[BUCKET]) < 0)
        return -1;
    margin = c->ls_margin;
    total_q = plan[BOOM].q + plan[ARM].q + plan[BUCKET].q;
    power_w = plan[BOOM].q * (plan[BOOM].p_in + margin) + plan[ARM].q * (plan[ARM].p_in + margin) +
              plan[BUCKET].q * (plan[BUCKET].p_in + margin);
    swing_q = fabs(share[SWING]) * c->swing_flow;
    if (swing_q > 0.0) {
        double motor_q;
        total_q += swing_q;
        if (divide(fabs(sw->rate), c->swing_max_rate, &motor_q) < 0)
            return -1;
        motor_q = motor_q * c->swing_flow;
        power_w += motor_q * (c->swing_pressure + margin);
    }
    factor = 1.0;
    if (total_q > c->pump_max_flow && divide(c->pump_max_flow, total_q, &factor) < 0)
        return -1;
    if (power_w * factor > c->available_w && divide(c->available_w, power_w, &factor) < 0)
        return -1;
    c->pump_factor = factor;
    c->pump_power = power_w * factor;
    for (i = 0; i < 3; i++) {
        Axis *joint = &c->ax[i];
        Cyl *f = &c->cyl[i];
        Plan *p = &plan[i];
        if (p->d == 0) {
            rate = 0.0;
            f->flow = 0.0;
            f->stalled = 0;
        }
        else {
            double q = p->q * factor;
            f->flow = q;
            f->stalled = q <= 0.0;
            if (divide((double)p->d * q * p->overrun, p->a_in * fabs(p->lever), &rate) < 0)
                return -1;
        }
        angle = joint->angle + rate * dt;
        if (angle <= joint->min_rad) {
            angle = joint->min_rad;
            rate = 0.0;
        }
        else if (angle >= joint->max_rad) {
            angle = joint->max_rad;
            rate = 0.0;
        }
        joint->angle = angle;
        joint->rate = rate;
    }
    /* SwingDrive.step_rate */
    {
        double target = share[SWING] * factor * c->swing_max_rate;
        double a_max, dv, limit, used;
        if (divide(c->swing_torque, c->swing_inertia + c->extra_inertia, &a_max) < 0)
            return -1;
        dv = target - c->swing_rate;
        limit = a_max * dt;
        if (dv > limit) {
            dv = limit;
            used = 1.0;
        }
        else if (dv < -limit) {
            dv = -limit;
            used = 1.0;
        }
        else if (limit > 0.0) {
            if (divide(fabs(dv), limit, &used) < 0)
                return -1;
        }
        else
            used = 0.0;
        c->swing_pressure = used * c->swing_relief;
        c->swing_rate += dv;
        rate = c->swing_rate;
    }
    sw->rate = rate;
    angle = sw->angle + rate * dt;
    if ((angle > M_PI || angle <= -M_PI) && py_remainder(angle, 2.0 * M_PI, &angle) < 0)
        return -1;
    sw->angle = angle;
    c->steps += 1;
    c->t_s += dt;
    return 0;
}

static int command_of(PyObject *commands, PyObject *name, double *out)
{
    PyObject *v;
    if (PyDict_CheckExact(commands)) {
        v = PyDict_GetItemWithError(commands, name);
        if (v == NULL) {
            if (PyErr_Occurred())
                return -1;
            *out = 0.0;
            return 0;
        }
        Py_INCREF(v);
    }
    else {
        PyObject *zero = PyFloat_FromDouble(0.0);
        if (zero == NULL)
            return -1;
        v = PyObject_CallMethodObjArgs(commands, S_get, name, zero, NULL);
        Py_DECREF(zero);
        if (v == NULL)
            return -1;
    }
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *core_run(Core *c, PyObject *args)
{
    PyObject *commands;
    Py_ssize_t n, k;
    double command[N_AXES];
    int i, synced = 0;
    if (!PyArg_ParseTuple(args, "On", &commands, &n))
        return NULL;
    if (c->plant == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "sim._native.Core: not made from a plant");
        return NULL;
    }
    if (n <= 0)
        Py_RETURN_NONE;
    for (i = 0; i < N_AXES; i++)
        if (command_of(commands, S_names[i], &command[i]) < 0)
            return NULL;
    if (sync_in(c) < 0)
        return NULL;
    for (k = 0; k < n; k++) {
        synced = 0;
        if (step(c, command) < 0) {
            PyObject *type, *value, *tb;
            PyErr_Fetch(&type, &value, &tb);
            sync_out(c);
            PyErr_Restore(type, value, tb);
            return NULL;
        }
        if (c->carves && c->steps % c->carve_every == 0) {
            PyObject *r;
            if (sync_out(c) < 0)
                return NULL;
            r = PyObject_CallMethodNoArgs(c->plant, S_earthwork);
            if (r == NULL)
                return NULL;
            Py_DECREF(r);
            if (sync_in(c) < 0)
                return NULL;
            synced = 1;
        }
    }
    if (!synced && sync_out(c) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* -- construction ---------------------------------------------------------------------- */

static int take_linkage(Cyl *f, PyObject *linkage)
{
    PyObject *slopes, *seq;
    Py_ssize_t i, n;
    double points;
    if (get_double(linkage, "min_rad", &f->lk_min) < 0 || get_double(linkage, "step_rad", &f->lk_step) < 0 ||
        get_double(linkage, "n", &points) < 0)
        return -1;
    f->lk_n = (Py_ssize_t)points;
    slopes = PyObject_GetAttrString(linkage, "_slopes");
    if (slopes == NULL)
        return -1;
    seq = PySequence_Fast(slopes, "sim._native: a linkage's slopes must be a sequence");
    Py_DECREF(slopes);
    if (seq == NULL)
        return -1;
    n = PySequence_Fast_GET_SIZE(seq);
    if (f->lk_n < 3 || n != f->lk_n - 1) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "sim._native: a linkage table needs n - 1 slopes, n >= 3");
        return -1;
    }
    f->slopes = PyMem_Malloc(n * sizeof(double));
    if (f->slopes == NULL) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return -1;
    }
    for (i = 0; i < n; i++) {
        f->slopes[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (f->slopes[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

static int take_spool(Axis *a, PyObject *spool, double dt)
{
    PyObject *delay;
    double lag;
    if (get_double(spool, "lag_s", &lag) < 0 || get_double(spool, "deadband", &a->deadband) < 0)
        return -1;
    /* Spool.step's alpha for this step */
    a->alpha = lag > 0.0 ? 1.0 - exp(-dt / lag) : 1.0;
    delay = PyObject_GetAttrString(spool, "delay");
    if (delay == NULL)
        return -1;
    if (delay != Py_None) {
        PyObject *seq = PySequence_Fast(delay, "sim._native: a spool's delay must be a sequence");
        Py_ssize_t i;
        Py_DECREF(delay);
        if (seq == NULL)
            return -1;
        a->delay_n = PySequence_Fast_GET_SIZE(seq);
        a->delay = PyMem_Malloc((a->delay_n > 0 ? a->delay_n : 1) * sizeof(double));
        if (a->delay == NULL) {
            Py_DECREF(seq);
            PyErr_NoMemory();
            return -1;
        }
        for (i = 0; i < a->delay_n; i++) {
            a->delay[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
            if (a->delay[i] == -1.0 && PyErr_Occurred()) {
                Py_DECREF(seq);
                return -1;
            }
        }
        Py_DECREF(seq);
    }
    else
        Py_DECREF(delay);
    return 0;
}

static int module_double(const char *module, const char *name, double *out)
{
    PyObject *m = PyImport_ImportModule(module);
    int r;
    if (m == NULL)
        return -1;
    r = get_double(m, name, out);
    Py_DECREF(m);
    return r;
}

static int take_soil(Core *c, PyObject *soil)
{
    PyObject *table, *seq;
    Py_ssize_t i;
    if (get_double(soil, "unit_weight", &c->unit_weight) < 0 || get_double(soil, "width_m", &c->soil_width) < 0 ||
        get_double_path(soil, "soil", "cohesion_pa", &c->cohesion) < 0 ||
        get_double_path(soil, "soil", "adhesion_pa", &c->adhesion) < 0 ||
        module_double("sim.soil", "RAKE_MIN_DEG", &c->rake_min) < 0 ||
        module_double("sim.soil", "RAKE_MAX_DEG", &c->rake_max) < 0 ||
        module_double("sim.soil", "RAKE_STEP_DEG", &c->rake_step) < 0)
        return -1;
    table = PyObject_GetAttrString(soil, "table");
    if (table == NULL)
        return -1;
    seq = PySequence_Fast(table, "sim._native: the soil's table must be a sequence");
    Py_DECREF(table);
    if (seq == NULL)
        return -1;
    c->table_n = PySequence_Fast_GET_SIZE(seq);
    if (c->table_n > N_RAKE_MAX) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "sim._native: the soil's rake table is too long");
        return -1;
    }
    for (i = 0; i < c->table_n; i++) {
        PyObject *f = PySequence_Fast_GET_ITEM(seq, i);
        Factors *t = &c->table[i];
        if (get_double(f, "n_gamma", &t->n_gamma) < 0 || get_double(f, "n_c", &t->n_c) < 0 ||
            get_double(f, "n_q", &t->n_q) < 0 || get_double(f, "n_ca", &t->n_ca) < 0) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

static int core_init(Core *c, PyObject *args, PyObject *kwds)
{
    static const char *names[N_AXES] = {"boom", "arm", "bucket", "swing"};
    PyObject *plant, *functions = NULL, *joints = NULL, *swing = NULL, *ledger = NULL, *soil = NULL;
    PyObject *placement = NULL, *terrain = NULL, *figures = NULL, *weights = NULL, *geometry = NULL;
    Field *fl = c->fields;
    double number;
    int i, r = -1;
    if (!PyArg_ParseTuple(args, "O", &plant))
        return -1;
    if (c->plant != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "sim._native.Core: already made");
        return -1;
    }
    Py_INCREF(plant);
    c->plant = plant;
    if (get_double(plant, "step_s", &c->dt) < 0 || get_double(plant, "pump_factor", &c->pump_factor) < 0 ||
        get_double(plant, "pump_power_w", &c->pump_power) < 0 || get_double(plant, "soil_force_n", &c->soil_force) < 0 ||
        get_double(plant, "_available_w", &c->available_w) < 0)
        goto done;
    if (get_double(plant, "carve_every", &number) < 0)
        goto done;
    c->carve_every = (long long)number;
    if (c->carve_every < 1) {
        PyErr_SetString(PyExc_ValueError, "sim._native: carve_every must be at least 1");
        goto done;
    }
    functions = PyObject_GetAttrString(plant, "functions");
    joints = PyObject_GetAttrString(plant, "joints");
    swing = PyObject_GetAttrString(plant, "swing");
    ledger = PyObject_GetAttrString(plant, "ledger");
    figures = PyObject_GetAttrString(plant, "figures");
    weights = PyObject_GetAttrString(plant, "_weights");
    geometry = PyObject_GetAttrString(plant, "geometry");
    soil = PyObject_GetAttrString(plant, "soil");
    placement = PyObject_GetAttrString(plant, "placement");
    terrain = PyObject_GetAttrString(plant, "terrain");
    if (!functions || !joints || !swing || !ledger || !figures || !weights || !geometry || !soil || !placement ||
        !terrain)
        goto done;
    if (!PyDict_Check(joints) || !PyDict_Check(functions)) {
        PyErr_SetString(PyExc_TypeError, "sim._native: the plant's joints and functions must be dicts");
        goto done;
    }
    for (i = 0; i < N_AXES; i++) {
        Axis *a = &c->ax[i];
        PyObject *joint = PyDict_GetItemString(joints, names[i]), *holder, *spool;
        if (joint == NULL) {
            PyErr_Format(PyExc_KeyError, "sim._native: the plant has no joint %s", names[i]);
            goto done;
        }
        if (get_double(joint, "min_rad", &a->min_rad) < 0 || get_double(joint, "max_rad", &a->max_rad) < 0 ||
            get_double(joint, "rate_rad_s", &a->rate) < 0 ||
            field_bind(&fl[F_ANGLE + i], joint, "angle_rad") < 0 || field_bind(&fl[F_RATE + i], joint, "rate_rad_s") < 0)
            goto done;
        if (i < 3) {
            Cyl *f = &c->cyl[i];
            PyObject *state, *linkage, *stalled;
            holder = PyDict_GetItemString(functions, names[i]);
            if (holder == NULL) {
                PyErr_Format(PyExc_KeyError, "sim._native: the plant has no function %s", names[i]);
                goto done;
            }
            if (get_double(holder, "a_bore", &f->a_bore) < 0 || get_double(holder, "a_rod", &f->a_rod) < 0 ||
                get_double(holder, "max_rate_rad_s", &f->max_rate) < 0)
                goto done;
            state = PyObject_GetAttrString(holder, "state");
            if (state == NULL)
                goto done;
            stalled = PyObject_GetAttrString(state, "stalled");
            f->stalled = stalled != NULL ? PyObject_IsTrue(stalled) : -1;
            Py_XDECREF(stalled);
            if (f->stalled < 0 || get_double(state, "flow_m3_s", &f->flow) < 0 ||
                field_bind(&fl[F_FLOW + i], state, "flow_m3_s") < 0 ||
                field_bind(&fl[F_STALLED + i], state, "stalled") < 0 ||
                field_bind(&fl[F_INLET + i], state, "inlet_pa") < 0 ||
                field_bind(&fl[F_OUTLET + i], state, "outlet_pa") < 0) {
                Py_DECREF(state);
                goto done;
            }
            Py_DECREF(state);
            linkage = PyObject_GetAttrString(holder, "linkage");
            if (linkage == NULL)
                goto done;
            r = take_linkage(f, linkage);
            Py_DECREF(linkage);
            if (r < 0)
                goto done;
            r = -1;
        }
        else
            holder = swing;
        spool = PyObject_GetAttrString(holder, "spool");
        if (spool == NULL)
            goto done;
        if (take_spool(a, spool, c->dt) < 0 || field_bind(&fl[F_POSITION + i], spool, "position") < 0 ||
            field_bind(&fl[F_STUCK + i], holder, "stuck") < 0) {
            Py_DECREF(spool);
            goto done;
        }
        Py_DECREF(spool);
    }
    if (get_double(swing, "max_rate_rad_s", &c->swing_max_rate) < 0 ||
        get_double(figures, "pump_max_flow_m3_s", &c->pump_max_flow) < 0 ||
        get_double(figures, "relief_pa", &c->relief) < 0 || get_double(figures, "swing_relief_pa", &c->swing_relief) < 0 ||
        get_double(figures, "ls_margin_pa", &c->ls_margin) < 0 || get_double(figures, "overrun_max", &c->overrun_max) < 0 ||
        get_double(figures, "overrun_ref_pa", &c->overrun_ref) < 0 ||
        get_double(figures, "swing_torque_nm", &c->swing_torque) < 0 ||
        get_double(figures, "swing_inertia_kg_m2", &c->swing_inertia) < 0 ||
        get_double(figures, "swing_flow_m3_s", &c->swing_flow) < 0 || get_double(weights, "l1", &c->w_l1) < 0 ||
        get_double(weights, "l2", &c->w_l2) < 0 || get_double(weights, "boom_com_m", &c->boom_com) < 0 ||
        get_double(weights, "arm_com_m", &c->arm_com) < 0 || get_double(weights, "bucket_com_m", &c->bucket_com) < 0 ||
        get_double(weights, "payload_com_m", &c->payload_com) < 0 || get_double(weights, "m_boom", &c->m_boom) < 0 ||
        get_double(weights, "m_arm", &c->m_arm) < 0 || get_double(weights, "m_bucket", &c->m_bucket) < 0 ||
        module_double("sim.hydraulics", "G_M_S2", &c->g) < 0 ||
        get_double(geometry, "boom_length_m", &c->l1) < 0 || get_double(geometry, "arm_length_m", &c->l2) < 0 ||
        get_double(geometry, "bucket_length_m", &c->l3) < 0 ||
        get_double(geometry, "bucket_width_m", &c->bucket_width) < 0 ||
        module_double("sim.plant", "BUCKET_BOTTOM_OFFSET_RAD", &c->bottom_offset) < 0 ||
        field_bind(&fl[F_SWING_RATE], swing, "rate_rad_s") < 0 ||
        field_bind(&fl[F_SWING_PRESSURE], swing, "pressure_pa") < 0 ||
        field_bind(&fl[F_PUMP_FACTOR], plant, "pump_factor") < 0 ||
        field_bind(&fl[F_PUMP_POWER], plant, "pump_power_w") < 0 ||
        field_bind(&fl[F_SOIL_FORCE], plant, "soil_force_n") < 0 ||
        field_bind(&fl[F_CUT_DEPTH], plant, "cut_depth_m") < 0 || field_bind(&fl[F_T_S], plant, "t_s") < 0 ||
        field_bind(&fl[F_STEPS], plant, "steps") < 0 || field_bind(&fl[F_PAYLOAD], plant, "_payload_kg") < 0 ||
        field_bind(&fl[F_EXTRA_INERTIA], plant, "_extra_inertia") < 0 ||
        field_bind(&fl[F_BUCKET], ledger, "bucket_m3") < 0)
        goto done;
    if (placement != Py_None &&
        (get_double(placement, "x_m", &c->px) < 0 || get_double(placement, "y_m", &c->py) < 0 ||
         get_double(placement, "h_m", &c->ph) < 0 || get_double(placement, "heading_rad", &c->heading) < 0 ||
         get_double(placement, "foot_forward_m", &c->foot_forward) < 0 ||
         get_double(placement, "foot_height_m", &c->foot_height) < 0))
        goto done;
    if (terrain != Py_None) {
        Py_INCREF(terrain);
        c->terrain = terrain;
        if (get_double(terrain, "x0_m", &c->x0) < 0 || get_double(terrain, "y0_m", &c->y0) < 0 ||
            get_double(terrain, "cell_m", &c->cell) < 0 ||
            field_bind(&fl[F_CEILING_BOUND], terrain, "ceiling_bound_m") < 0 ||
            field_bind(&fl[F_MAX_HEIGHT], terrain, "max_height_m") < 0 ||
            field_bind(&fl[F_HEIGHTS], terrain, "heights_m") < 0 || field_bind(&fl[F_CEILING], terrain, "_ceiling") < 0)
            goto done;
    }
    c->soil_on = soil != Py_None && placement != Py_None && terrain != Py_None;
    c->carves = terrain != Py_None && placement != Py_None;
    if (soil != Py_None && take_soil(c, soil) < 0)
        goto done;
    r = sync_in(c);
done:
    Py_XDECREF(functions);
    Py_XDECREF(joints);
    Py_XDECREF(swing);
    Py_XDECREF(ledger);
    Py_XDECREF(figures);
    Py_XDECREF(weights);
    Py_XDECREF(geometry);
    Py_XDECREF(soil);
    Py_XDECREF(placement);
    Py_XDECREF(terrain);
    return r;
}

static int core_traverse(Core *c, visitproc visit, void *arg)
{
    int i;
    Py_VISIT(c->plant);
    Py_VISIT(c->terrain);
    Py_VISIT(c->heights_obj);
    Py_VISIT(c->ceiling_obj);
    for (i = 0; i < N_FIELDS; i++) {
        Py_VISIT(c->fields[i].obj);
        Py_VISIT(c->fields[i].dict);
    }
    return 0;
}

static int core_clear(Core *c)
{
    int i;
    if (c->heights_obj != NULL) {
        PyBuffer_Release(&c->heights);
        Py_CLEAR(c->heights_obj);
    }
    if (c->ceiling_obj != NULL) {
        PyBuffer_Release(&c->ceiling);
        Py_CLEAR(c->ceiling_obj);
    }
    Py_CLEAR(c->plant);
    Py_CLEAR(c->terrain);
    for (i = 0; i < N_FIELDS; i++)
        field_clear(&c->fields[i]);
    return 0;
}

static void core_dealloc(Core *c)
{
    int i;
    PyObject_GC_UnTrack(c);
    core_clear(c);
    for (i = 0; i < N_AXES; i++)
        PyMem_Free(c->ax[i].delay);
    for (i = 0; i < 3; i++)
        PyMem_Free(c->cyl[i].slopes);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

static PyMethodDef core_methods[] = {
    {"run", (PyCFunction)core_run, METH_VARARGS,
     "run(commands, n): n physics steps with the valve outputs `commands` (joint name -> -1..1)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "sim._native.Core",
    .tp_doc = "The physics step of one ExcavatorPlant (sim/plant.py), in C.",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)core_init,
    .tp_dealloc = (destructor)core_dealloc,
    .tp_traverse = (traverseproc)core_traverse,
    .tp_clear = (inquiry)core_clear,
    .tp_methods = core_methods,
};

static PyObject *hypot_py(PyObject *self, PyObject *args)
{
    double x, y;
    if (!PyArg_ParseTuple(args, "dd", &x, &y))
        return NULL;
    return PyFloat_FromDouble(py_hypot(x, y));
}

static PyMethodDef methods[] = {
    {"hypot", hypot_py, METH_VARARGS, "hypot(x, y): math.hypot as this module computes it."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", NULL, -1, methods};

static int intern_all(void)
{
    static const char *names[N_AXES] = {"boom", "arm", "bucket", "swing"};
    int i;
    if ((S_earthwork = PyUnicode_InternFromString("_earthwork")) == NULL ||
        (S_get = PyUnicode_InternFromString("get")) == NULL)
        return -1;
    for (i = 0; i < N_AXES; i++)
        if ((S_names[i] = PyUnicode_InternFromString(names[i])) == NULL)
            return -1;
    return 0;
}

PyMODINIT_FUNC PyInit__native(void)
{
    PyObject *m;
    if (intern_all() < 0 || PyType_Ready(&CoreType) < 0)
        return NULL;
    m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(m, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
