/*
 * flypend.controllers._kernels: the observer's propagation and correction in C
 * (an optional speed-up).
 *
 * propagate(), correct() and measure() are those of controllers/_kernels_py.py (the
 * same signatures), written there over the model in controllers/dynamics.py
 * (vehicle_dynamics, mount_accel, pendulum_accel, quat_to_euler, mount_point). Here they
 * are spelled out statement for statement: the same operand
 * order, IEEE double arithmetic (built with -ffp-contract=off, no fast-math) and the
 * C library's sin, cos, exp and sqrt that CPython's math module calls. The results are
 * the same floats (tests/controllers/test_controllers_fastpath.py checks it), and the same
 * exceptions: ValueError where math.sqrt or math.cos/sin would raise (a negative
 * square root, an infinite angle), ZeroDivisionError where a float division would.
 * One difference: a span of more than 1e15 substeps raises OverflowError here, where
 * the Python would run for ever.
 *
 * measure() (a motion-capture sample to the measured states) the same way: the same
 * floats, atan2 and asin.
 *
 * observe() is PendulumController.observe_values for a sample it accepts: its gates,
 * measure(), Observer.update's update() and _taken's bookkeeping in one call, on the
 * controller's and its observer's attributes (their constants bound once in tuples);
 * anything else (a refusal, the first sample, ...) it hands back untouched, and the
 * Python, its twin, takes the sample.
 *
 * project_circle() is Observer.project_circle's call of circle_step on the observer's
 * attributes.
 *
 * observe_capture() is observe() of a decoded motion-capture datagram (the ground node's
 * usual capture) without unpacking it in Python.
 *
 * record() is Observer.record_command's usual command (the history appended to); anything
 * else it hands back to the Python, its twin.
 *
 * circle_law() is the circle law without integral action or learning, and
 * circle_step() the command step on the circle: propagate() (again without the pendulum
 * if it falls on the way), the ground hold, then circle_law() (Observer.project_circle).
 *
 * track_row() writes one row of a flight log's tracking errors (the truth against the
 * nominal, in O and in the rotating frame C) as doubles into a buffer.
 *
 * Units and frames as in the Python: frame O z up, states STATE_NAMES order
 * (x y z vx vy vz alpha beta gamma r s r_dot s_dot) [m, m/s, rad], inputs
 * (omega_x, omega_y, omega_z [rad/s], a [m/s^2]), times [s].
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <string.h>

#include "_slots.h"

#define NX 13
#define NU 4

typedef struct {
    double g, L, d, itau;
    int pend, based;
} Model;

static int domain_error(void) {
    PyErr_SetString(PyExc_ValueError, "math domain error");
    return -1;
}

static int zero_division(void) {
    PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
    return -1;
}

/* cos and sin of a, as math.cos / math.sin (which refuse an infinite angle) */
static int trig(double a, double *c, double *s) {
    if (isinf(a))
        return domain_error();
    *c = cos(a);
    *s = sin(a);
    return 0;
}

/* one evaluation of the pendulum accelerations (rdd, sdd): dynamics.pendulum_accel */
static int pendulum(const Model *m, double pax, double pay, double paz, double r, double s,
                    double rd, double sd, double *rdd, double *sdd) {
    double LL = m->L * m->L;
    double zeta2 = LL - r * r - s * s;
    if (zeta2 < 0.0)
        return domain_error();
    double zeta = sqrt(zeta2);
    if (zeta == 0.0)
        return zero_division();
    double jr = -r / zeta, js = -s / zeta;
    double rs_dot = r * rd + s * sd;
    if (zeta2 * zeta == 0.0) /* underflow next to the horizontal */
        return zero_division();
    double c = paz + m->g + (-(rd * rd + sd * sd) / zeta - rs_dot * rs_dot / (zeta2 * zeta));
    double b1 = -pax - jr * c;
    double b2 = -pay - js * c;
    double m11 = 1.0 + jr * jr;
    double m12 = jr * js;
    double m22 = 1.0 + js * js;
    double det = m11 * m22 - m12 * m12;
    if (det == 0.0) /* cancels to zero within 1e-16 of r^2 + s^2 = L^2 */
        return zero_division();
    *rdd = (m22 * b1 - m12 * b2) / det;
    *sdd = (m11 * b2 - m12 * b1) / det;
    return 0;
}

/* the vehicle derivatives at attitude (al, be, ga) with inputs u (dynamics.vehicle_dynamics);
   the pendulum's base acceleration (pax, pay, paz) too when the model is based
   (dynamics.mount_accel with omega' = (c - u) itau) */
static int vehicle(const Model *m, double al, double be, double ga, const double u[NU],
                   const double c[NU], double *ax, double *ay, double *az, double *ad,
                   double *bd, double *gd, double *pax, double *pay, double *paz) {
    double ca, sa, cb, sb, cg, sg;
    if (trig(al, &ca, &sa) || trig(be, &cb, &sb) || trig(ga, &cg, &sg))
        return -1;
    *ax = u[3] * (ca * sb * cg + sa * sg);
    *ay = u[3] * (sa * sb * cg - ca * sg);
    *az = u[3] * cb * cg - m->g;
    if (cb == 0.0)
        return zero_division();
    *ad = (sg * u[1] + cg * u[2]) / cb;
    *bd = cg * u[1] - sg * u[2];
    *gd = u[0] + sb * *ad;
    if (m->based) {
        double d = m->d, itau = m->itau;
        double bx = ((c[1] - u[1]) * itau + u[2] * u[0]) * d;
        double by = (-(c[0] - u[0]) * itau + u[2] * u[1]) * d;
        double bz = -(u[0] * u[0] + u[1] * u[1]) * d;
        *pax = *ax + ca * cb * bx + (ca * sb * sg - sa * cg) * by + (ca * sb * cg + sa * sg) * bz;
        *pay = *ay + sa * cb * bx + (sa * sb * sg + ca * cg) * by + (sa * sb * cg - ca * sg) * bz;
        *paz = *az - sb * bx + cb * sg * by + cb * cg * bz;
    } else {
        *pax = *ax;
        *pay = *ay;
        *paz = *az;
    }
    return 0;
}

/* nsub midpoint RK2 substeps of length h; x, u updated in place (_kernels_py._rk2) */
static int rk2(const Model *m, double x[NX], double u[NU], const double c[NU], double h,
               long long nsub, double er, double et, double lr, double lt) {
    double hh = 0.5 * h;
    for (long long k = 0; k < nsub; k++) {
        double um[NU] = {c[0] + (u[0] - c[0]) * lr, c[1] + (u[1] - c[1]) * lr,
                         c[2] + (u[2] - c[2]) * lr, c[3] + (u[3] - c[3]) * lt};
        double ax, ay, az, ad, bd, gd, pax, pay, paz, rdd = 0.0, sdd = 0.0;
        if (vehicle(m, x[6], x[7], x[8], u, c, &ax, &ay, &az, &ad, &bd, &gd, &pax, &pay, &paz))
            return -1;
        if (m->pend && pendulum(m, pax, pay, paz, x[9], x[10], x[11], x[12], &rdd, &sdd))
            return -1;
        double vxm = x[3] + hh * ax, vym = x[4] + hh * ay, vzm = x[5] + hh * az;
        double alm = x[6] + hh * ad, bem = x[7] + hh * bd, gam = x[8] + hh * gd;
        double rm = x[9] + hh * x[11], sm = x[10] + hh * x[12];
        double rdm = x[11] + hh * rdd, sdm = x[12] + hh * sdd;
        if (vehicle(m, alm, bem, gam, um, c, &ax, &ay, &az, &ad, &bd, &gd, &pax, &pay, &paz))
            return -1;
        x[0] = x[0] + h * vxm;
        x[1] = x[1] + h * vym;
        x[2] = x[2] + h * vzm;
        x[3] = x[3] + h * ax;
        x[4] = x[4] + h * ay;
        x[5] = x[5] + h * az;
        x[6] = x[6] + h * ad;
        x[7] = x[7] + h * bd;
        x[8] = x[8] + h * gd;
        if (m->pend) {
            if (pendulum(m, pax, pay, paz, rm, sm, rdm, sdm, &rdd, &sdd))
                return -1;
            x[9] = x[9] + h * rdm;
            x[10] = x[10] + h * sdm;
            x[11] = x[11] + h * rdd;
            x[12] = x[12] + h * sdd;
        }
        u[0] = c[0] + (u[0] - c[0]) * er;
        u[1] = c[1] + (u[1] - c[1]) * er;
        u[2] = c[2] + (u[2] - c[2]) * er;
        u[3] = c[3] + (u[3] - c[3]) * et;
    }
    if (!m->pend)
        x[9] = x[10] = x[11] = x[12] = 0.0;
    return 0;
}

/* n floats from a list or tuple; -1 with an exception set otherwise */
static int read_floats(PyObject *obj, double *out, Py_ssize_t n, const char *what) {
    /* an exact list or tuple of n exact floats: their values, as PyFloat_AsDouble gives */
    PyObject **fast = NULL;
    if (PyList_CheckExact(obj) && PyList_GET_SIZE(obj) == n)
        fast = ((PyListObject *)obj)->ob_item;
    else if (PyTuple_CheckExact(obj) && PyTuple_GET_SIZE(obj) == n)
        fast = ((PyTupleObject *)obj)->ob_item;
    if (fast != NULL) {
        Py_ssize_t i = 0;
        while (i < n && PyFloat_CheckExact(fast[i])) {
            out[i] = PyFloat_AS_DOUBLE(fast[i]);
            i++;
        }
        if (i == n)
            return 0;
    }
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n,
                     PySequence_Fast_GET_SIZE(seq));
        Py_DECREF(seq);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(items[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

/* a tuple of n new floats (what Py_BuildValue("(dd...)") builds) */
static PyObject *float_tuple(const double *v, Py_ssize_t n) {
    PyObject *t = PyTuple_New(n);
    if (t == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static PyObject *float_list(const double *v, Py_ssize_t n) {
    PyObject *list = PyList_New(n);
    if (list == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, f);
    }
    return list;
}

/* ht[i] as a double (the history is a list of floats) */
static int hist_time(PyObject *ht, Py_ssize_t i, double *t) {
    *t = PyFloat_AsDouble(PyList_GET_ITEM(ht, i));
    return (*t == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* first index with ht[i] > t, as bisect.bisect_right */
static Py_ssize_t bisect_right(PyObject *ht, double t) {
    Py_ssize_t lo = 0, hi = PyList_GET_SIZE(ht);
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        double v;
        if (hist_time(ht, mid, &v))
            return -1;
        if (t < v)
            hi = mid;
        else
            lo = mid + 1;
    }
    return lo;
}

/* the propagation's arguments, read from the first 16 of propagate() and update() */
typedef struct {
    double t0, t1, max_sub, tr, tt, hover[NU];
    PyObject *ht, *hu;
    Model m;
} Prop;

static int read_prop(PyObject *const *args, double x[NX], double u[NU], Prop *p) {
    if (read_floats(args[0], x, NX, "xs") || read_floats(args[1], u, NU, "ua") ||
        read_floats(args[6], p->hover, NU, "hover"))
        return -1;
    p->ht = args[4];
    p->hu = args[5];
    if (!PyList_Check(p->ht) || !PyList_Check(p->hu) ||
        PyList_GET_SIZE(p->ht) != PyList_GET_SIZE(p->hu)) {
        PyErr_SetString(PyExc_TypeError, "hist_t and hist_u must be lists of one length");
        return -1;
    }
    p->t0 = PyFloat_AsDouble(args[2]);
    p->t1 = PyFloat_AsDouble(args[3]);
    int pend = PyObject_IsTrue(args[7]), based = PyObject_IsTrue(args[15]);
    p->max_sub = PyFloat_AsDouble(args[8]);
    Model m = {PyFloat_AsDouble(args[9]), PyFloat_AsDouble(args[10]), PyFloat_AsDouble(args[13]),
               PyFloat_AsDouble(args[14]), pend, based && pend};
    p->m = m;
    p->tr = PyFloat_AsDouble(args[11]);
    p->tt = PyFloat_AsDouble(args[12]);
    if (PyErr_Occurred() || pend < 0 || based < 0)
        return -1;
    return 0;
}

/* x, u from p->t0 to p->t1 in place; -1 with an exception set */
static int run_prop(const Prop *p, double x[NX], double u[NU]) {
    PyObject *ht = p->ht, *hu = p->hu;
    double t1 = p->t1, c[NU];
    Py_ssize_t n = PyList_GET_SIZE(ht);
    Py_ssize_t i = bisect_right(ht, p->t0);
    if (i < 0)
        return -1;
    if (i) {
        if (read_floats(PyList_GET_ITEM(hu, i - 1), c, NU, "hist_u"))
            return -1;
    } else {
        memcpy(c, p->hover, sizeof c);
    }
    double a = p->t0;
    while (a < t1) {
        double hi = 0.0, b = t1;
        if (i < n) {
            if (hist_time(ht, i, &hi))
                return -1;
            if (hi < t1)
                b = hi;
        }
        double span = b - a;
        if (span <= 0.0) { /* a command acting at the same instant as the previous one */
            if (read_floats(PyList_GET_ITEM(hu, i), c, NU, "hist_u"))
                return -1;
            i++;
            continue;
        }
        double q = ceil(span / p->max_sub - 1e-9);
        if (isnan(q)) { /* as math.ceil */
            PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
            return -1;
        }
        if (isinf(q) || q > 1e15) {
            PyErr_SetString(PyExc_OverflowError, "too many substeps");
            return -1;
        }
        long long nsub = q < 1.0 ? 1 : (long long)q;
        double h = span / (double)nsub;
        double er = p->tr > 0.0 ? exp(-h / p->tr) : 0.0;
        double et = p->tt > 0.0 ? exp(-h / p->tt) : 0.0;
        if (rk2(&p->m, x, u, c, h, nsub, er, et, sqrt(er), sqrt(et)))
            return -1;
        if (b < t1 || (i < n && hi == t1)) {
            if (read_floats(PyList_GET_ITEM(hu, i), c, NU, "hist_u"))
                return -1;
            i++;
        }
        a = b;
    }
    return 0;
}

static PyObject *lists_pair(const double *x, const double *u) {
    PyObject *xs = float_list(x, NX);
    if (xs == NULL)
        return NULL;
    PyObject *us = float_list(u, NU);
    if (us == NULL) {
        Py_DECREF(xs);
        return NULL;
    }
    PyObject *res = PyTuple_Pack(2, xs, us);
    Py_DECREF(xs);
    Py_DECREF(us);
    return res;
}

PyDoc_STRVAR(propagate_doc,
             "propagate(xs, ua, t0, t1, hist_t, hist_u, hover, pend, max_substep, g, L,\n"
             "          tau_rate, tau_thrust, mount_d, mount_itau, based) -> (xs, ua)\n\n"
             "_kernels_py.propagate in C: the same arguments (the observer's state\n"
             "and command history spelled out) and the same floats.");

static PyObject *propagate(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 16) {
        PyErr_Format(PyExc_TypeError, "propagate takes 16 arguments, got %zd", nargs);
        return NULL;
    }
    double x[NX], u[NU];
    Prop p;
    if (read_prop(args, x, u, &p) || run_prop(&p, x, u))
        return NULL;
    return lists_pair(x, u);
}

PyDoc_STRVAR(correct_doc,
             "correct(xs, innov, gain) -> list\n\n"
             "_kernels_py.correct in C: xs[i] + sum_j gain[i, j] innov[j] for the\n"
             "rows of gain (a C-contiguous float64 array), the sum left to right from 0.0;\n"
             "the other entries of xs copied. The same floats.");

/* x[i] += sum_j gain[i, j] e[j] for the rows of gain (float64, C-contiguous, nc columns) */
static int apply_gain(PyObject *gain, double x[NX], const double *e, Py_ssize_t nc) {
    Py_buffer buf;
    if (PyObject_GetBuffer(gain, &buf, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    if (buf.ndim != 2 || strcmp(buf.format, "d") != 0 || buf.shape[1] != nc || nc > NX ||
        buf.shape[0] > NX) {
        PyErr_SetString(PyExc_ValueError, "gain must be a float64 (<= 13, len(innov)) array");
        PyBuffer_Release(&buf);
        return -1;
    }
    const double *g = (const double *)buf.buf;
    for (Py_ssize_t i = 0; i < buf.shape[0]; i++) {
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < nc; j++)
            acc += g[i * nc + j] * e[j];
        x[i] = x[i] + acc;
    }
    PyBuffer_Release(&buf);
    return 0;
}

static PyObject *correct(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "correct takes 3 arguments, got %zd", nargs);
        return NULL;
    }
    double x[NX], e[NX];
    if (read_floats(args[0], x, NX, "xs"))
        return NULL;
    Py_ssize_t nc = PySequence_Size(args[1]);
    if (nc < 0)
        return NULL;
    if (nc > NX) {
        PyErr_SetString(PyExc_ValueError, "gain must be a float64 (<= 13, len(innov)) array");
        return NULL;
    }
    if (read_floats(args[1], e, nc, "innov") || apply_gain(args[2], x, e, nc))
        return NULL;
    return float_list(x, NX);
}

/* a - 2 pi round(a / 2 pi) outside [-pi, pi], as _kernels_py._wrap (round half to even) */
static int wrap(double *a) {
    if (*a > M_PI || *a < -M_PI) {
        if (isinf(*a)) {
            PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
            return -1;
        }
        *a = *a - 2.0 * M_PI * nearbyint(*a / (2.0 * M_PI));
    }
    return 0;
}

PyDoc_STRVAR(update_doc,
             "update(xs, ua, t0, t1, hist_t, hist_u, hover, pend, max_substep, g, L,\n"
             "       tau_rate, tau_thrust, mount_d, mount_itau, based, meas, seen, gain,\n"
             "       gain_vehicle, limits, hold) -> (code, xs, ua, pendulum_valid, dvz)\n\n"
             "_kernels_py.update in C: the observer's prediction and correction with one\n"
             "sample, the same floats and the same exceptions.");

/* update()'s prediction and correction from x0, u0 (the estimate at p->t0) with the
   sample y (8 floats, MEASURED_NAMES), seen; limits lim (position, angle) or NULL; the
   corrected estimate and acting input at p->t1 in x, u, with *valid (pendulum_valid)
   and *dvz. 0 corrected, 1 or 2 refused (position, attitude), -1 with an exception. */
static int correct_sample(Prop *p, const double x0[NX], const double u0[NU], const double y[8],
                          int seen, PyObject *gain, PyObject *gain_vehicle, const double *lim,
                          int hold, double x[NX], double u[NU], int *valid, double *dvz) {
    int pend = p->m.pend;
    memcpy(x, x0, NX * sizeof(double));
    memcpy(u, u0, NU * sizeof(double));
    if (run_prop(p, x, u)) {
        /* the pendulum estimate fell over on the way: the vehicle alone */
        if (!PyErr_ExceptionMatches(PyExc_ValueError) &&
            !PyErr_ExceptionMatches(PyExc_ZeroDivisionError))
            return -1;
        PyErr_Clear();
        pend = 0;
        p->m.pend = p->m.based = 0;
        memcpy(x, x0, NX * sizeof(double));
        memcpy(u, u0, NU * sizeof(double));
        if (run_prop(p, x, u))
            return -1;
    }
    if (hold) { /* on the ground: the vehicle does not move */
        x[3] = x[4] = x[5] = 0.0;
        x[0] = x0[0];
        x[1] = x0[1];
        x[2] = x0[2];
    }
    double e[8];
    double ia = y[3] - x[6];
    if (wrap(&ia))
        return -1;
    e[0] = y[0] - x[0];
    e[1] = y[1] - x[1];
    e[2] = y[2] - x[2];
    e[3] = ia;
    e[4] = y[4] - x[7];
    e[5] = y[5] - x[8];
    if (lim != NULL) {
        double lp = lim[0], la = lim[1];
        if (!(fabs(e[0]) <= lp && fabs(e[1]) <= lp && fabs(e[2]) <= lp))
            return 1;
        if (!(fabs(ia) <= la && fabs(e[4]) <= la && fabs(e[5]) <= la))
            return 2;
    }
    double vz_pred = x[5];
    if (seen && pend) {
        e[6] = y[6] - x[9];
        e[7] = y[7] - x[10];
        if (apply_gain(gain, x, e, 8))
            return -1;
    } else {
        if (apply_gain(gain_vehicle, x, e, 6))
            return -1;
        if (seen) { /* (re)start the pendulum estimate from the marker */
            x[9] = y[6];
            x[10] = y[7];
            x[11] = x[12] = 0.0;
        } else if (!pend) {
            x[9] = x[10] = x[11] = x[12] = 0.0;
        }
    }
    *dvz = x[5] - vz_pred;
    if (hold) { /* on the ground: translation pinned to the measurement */
        x[0] = y[0];
        x[1] = y[1];
        x[2] = y[2];
        x[3] = x[4] = x[5] = 0.0;
    }
    if (wrap(&x[6]))
        return -1;
    *valid = seen || pend;
    return 0;
}

static PyObject *update(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 22) {
        PyErr_Format(PyExc_TypeError, "update takes 22 arguments, got %zd", nargs);
        return NULL;
    }
    double x0[NX], u0[NU], x[NX], u[NU], y[8], lim[2], dvz;
    Prop p;
    if (read_prop(args, x0, u0, &p) || read_floats(args[16], y, 8, "meas"))
        return NULL;
    int seen = PyObject_IsTrue(args[17]), hold = PyObject_IsTrue(args[21]);
    int limited = args[20] != Py_None, valid;
    if (seen < 0 || hold < 0 || (limited && read_floats(args[20], lim, 2, "limits")))
        return NULL;
    int code = correct_sample(&p, x0, u0, y, seen, args[18], args[19], limited ? lim : NULL,
                              hold, x, u, &valid, &dvz);
    if (code < 0)
        return NULL;
    if (code)
        return Py_BuildValue("(iOOOd)", code, Py_None, Py_None, Py_False, 0.0);
    PyObject *pair = lists_pair(x, u);
    if (pair == NULL)
        return NULL;
    /* (0, xs, ua, seen or pend, dvz), built directly (Py_BuildValue parses its format) */
    PyObject *dv = PyFloat_FromDouble(dvz), *zero = PyLong_FromLong(0), *res = NULL;
    if (dv != NULL && zero != NULL)
        res = PyTuple_Pack(5, zero, PyTuple_GET_ITEM(pair, 0), PyTuple_GET_ITEM(pair, 1),
                           valid ? Py_True : Py_False, dv);
    Py_XDECREF(dv);
    Py_XDECREF(zero);
    Py_DECREF(pair);
    return res;
}

/* n exact floats of a tuple into v; 0 if obj is not that (the Python decides) */
static int exact_tuple(PyObject *obj, Py_ssize_t n, double *v) {
    if (!PyTuple_CheckExact(obj) || PyTuple_GET_SIZE(obj) != n)
        return 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyTuple_GET_ITEM(obj, i);
        if (!PyFloat_CheckExact(f))
            return 0;
        v[i] = PyFloat_AS_DOUBLE(f);
    }
    return 1;
}

PyDoc_STRVAR(measure_doc,
             "measure(position, quaternion, marker, mount_offset, pendulum_length, L,\n"
             "        tolerance) -> (values, seen) or None\n\n"
             "_kernels_py.measure in C (with dynamics.quat_to_euler and mount_point),\n"
             "statement for statement: the same floats. None unless position, quaternion\n"
             "and marker are tuples of 3, 4 and 3 exact floats (the Python takes those).");

/* measure()'s values v (8) and *seen of the position p, quaternion q and marker mk;
   -1 with an exception (a zero quaternion) */
static int measure_core(const double p[3], const double q[4], const double mk[3], double d,
                        double ell, double L, double tol, double v[8], int *seen) {
    /* dynamics.quat_to_euler */
    double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    double n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
    if (!(n > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "quaternion has zero norm");
        return -1;
    }
    double nw = qw / n, nx = qx / n, ny = qy / n, nz = qz / n;
    v[3] = atan2(2.0 * (nw * nz + nx * ny), 1.0 - 2.0 * (ny * ny + nz * nz));
    double sb = 2.0 * (nw * ny - nz * nx);
    v[4] = asin(sb > 1.0 ? 1.0 : (sb < -1.0 ? -1.0 : sb));
    v[5] = atan2(2.0 * (nw * nx + ny * nz), 1.0 - 2.0 * (nx * nx + ny * ny));
    /* dynamics.mount_point, on the quaternion as given */
    double x = p[0], y = p[1], z = p[2], bx = x, by = y, bz = z;
    if (d != 0.0) {
        double f = 2.0 * d / (qw * qw + qx * qx + qy * qy + qz * qz);
        bx = x + f * (qx * qz + qw * qy);
        by = y + f * (qy * qz - qw * qx);
        bz = z + d - f * (qx * qx + qy * qy);
    }
    double dx = mk[0] - bx, dy = mk[1] - by, dz = mk[2] - bz;
    double dist = sqrt(dx * dx + dy * dy + dz * dz);
    *seen = isfinite(dist) && dz > 0.0 && fabs(dist - ell) <= tol * ell;
    v[0] = x;
    v[1] = y;
    v[2] = z;
    if (*seen) { /* dist >= dz > 0 */
        double k = L / dist;
        v[6] = k * dx;
        v[7] = k * dy;
    } else {
        v[6] = v[7] = Py_NAN;
    }
    return 0;
}

static PyObject *measure(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_Format(PyExc_TypeError, "measure takes 7 arguments, got %zd", nargs);
        return NULL;
    }
    double p[3], q[4], mk[3], v[8];
    int seen;
    if (!exact_tuple(args[0], 3, p) || !exact_tuple(args[1], 4, q) ||
        !exact_tuple(args[2], 3, mk))
        Py_RETURN_NONE;
    double d = PyFloat_AsDouble(args[3]), ell = PyFloat_AsDouble(args[4]);
    double L = PyFloat_AsDouble(args[5]), tol = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred() || measure_core(p, q, mk, d, ell, L, tol, v, &seen))
        return NULL;
    PyObject *t = float_tuple(v, 8);
    if (t == NULL)
        return NULL;
    PyObject *res = PyTuple_Pack(2, t, seen ? Py_True : Py_False);
    Py_DECREF(t);
    return res;
}

/* --- the circle law (controllers/_kernels_py.py circle_law), statement for statement --- */

/* math.asin(max(-1.0, min(1.0, v))): min and max as Python's (a NaN becomes 1.0) */
static double clip_unit(double v) {
    double m = v < 1.0 ? v : 1.0;
    return m > -1.0 ? m : -1.0;
}

/* a / b as a float division: ZeroDivisionError for b == 0 */
static int divide(double a, double b, double *out) {
    if (b == 0.0)
        return zero_division();
    *out = a / b;
    return 0;
}

/* a float attribute of obj (as the Python reads nom.omega, ...) */
/* the nominal's attribute names, interned once (PyObject_GetAttrString builds the
   string at every call) */
static PyObject *n_omega, *n_a0, *n_mu0, *n_nu0, *n_radius, *n_p0;

/* The nominal's attributes at their slots' offsets where that is what attribute access
   gives (the generic getattro, each name an object slot's member descriptor: a slots
   dataclass, as CircleNominal), checked once per type and version; else generically. */
enum { A_OMEGA, A_A0, A_MU0, A_NU0, A_RADIUS, A_P0, N_NOM };
static PyObject **nom_names[N_NOM] = {&n_omega, &n_a0, &n_mu0, &n_nu0, &n_radius, &n_p0};
static PyTypeObject *nom_tp;
static unsigned int nom_version;
static int nom_ok;
static Py_ssize_t nom_off[N_NOM];

/* obj's slot offsets for the nominal's names, or NULL: the generic access */
static const Py_ssize_t *nom_slots(PyObject *obj) {
    PyTypeObject *tp = Py_TYPE(obj);
    if (!(tp == nom_tp && valid_version(tp) && tp->tp_version_tag == nom_version)) {
        int ok = tp->tp_getattro == PyObject_GenericGetAttr;
        for (int i = 0; ok && i < N_NOM; i++) {
            nom_off[i] = slot_offset(tp, *nom_names[i]);
            ok = nom_off[i] > 0; /* a slot (not the __dict__: a frozen dataclass has none) */
        }
        nom_tp = NULL;
        if (!valid_version(tp)) /* (a type without a version: checked each time) */
            return NULL;
        nom_tp = tp;
        nom_version = tp->tp_version_tag;
        nom_ok = ok;
    }
    return nom_ok ? nom_off : NULL;
}

/* the nominal's attribute i as a double (as the Python reads nom.omega, ...) */
static int attr_float(PyObject *obj, int i, double *out) {
    const Py_ssize_t *off = nom_slots(obj);
    PyObject *v = off != NULL ? *(PyObject **)((char *)obj + off[i]) : NULL;
    if (v != NULL) /* (an empty slot: the generic access raises) */
        Py_INCREF(v);
    else if ((v = PyObject_GetAttr(obj, *nom_names[i])) == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* sum(k_i x_i) of n terms from 0.0, as the Python's _dot */
static double dot_n(const double *k, const double *x, int n) {
    double acc = 0.0;
    for (int i = 0; i < n; i++)
        acc += k[i] * x[i];
    return acc;
}

PyDoc_STRVAR(circle_law_doc,
             "circle_law(xs, tau_c, nom, center, xc0, kc, tau_rate, alpha_dot) -> tuple\n\n"
             "_kernels_py.circle_law in C (with conversion.to_rotating,\n"
             "body_rates_from_w_rates, yaw_rate_hold and CircleNominal.body_rate_derivatives\n"
             "spelled out): the same 19 floats and the same exceptions.");

/* the law's constant arguments (center, xc0, kc, tau_rate) read; -1 with an exception */
typedef struct {
    double ctr[3], xc0[12], k[3][12], tau_rate;
} Law;

static int read_law(PyObject *center, PyObject *xc0, PyObject *kc_obj, PyObject *tau_rate,
                    Law *w) {
    if (read_floats(center, w->ctr, 3, "center") || read_floats(xc0, w->xc0, 12, "xc0"))
        return -1;
    PyObject *kc = PySequence_Fast(kc_obj, "kc");
    if (kc == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(kc) != 3) {
        Py_DECREF(kc);
        PyErr_SetString(PyExc_ValueError, "kc: expected 3 rows");
        return -1;
    }
    for (int i = 0; i < 3; i++) {
        if (read_floats(PySequence_Fast_GET_ITEM(kc, i), w->k[i], 12, "kc row")) {
            Py_DECREF(kc);
            return -1;
        }
    }
    Py_DECREF(kc);
    w->tau_rate = PyFloat_AsDouble(tau_rate);
    return PyErr_Occurred() ? -1 : 0;
}

/* the circle law's 19 floats into out; -1 with an exception */
static int law_core(const double xs[NX], double tau_c, PyObject *nom, const Law *w,
                    double alpha_dot, double out[19]) {
    const double *ctr = w->ctr, *xc0 = w->xc0;
    const double(*k)[12] = w->k;
    double tau_rate = w->tau_rate;
    double omega, a0, radius, p0, mu0, nu0;
    if (attr_float(nom, A_OMEGA, &omega))
        return -1;
    double theta = omega * tau_c;
    /* conversion.to_rotating */
    double c, s, ca, sa, cb, sb, cg, sg;
    if (trig(theta, &c, &s))
        return -1;
    double X = xs[0] - ctr[0];
    double Y = xs[1] - ctr[1];
    double vx = xs[3], vy = xs[4], r = xs[9], s_ = xs[10], rd = xs[11], sd = xs[12];
    double u = c * X + s * Y;
    double v = -s * X + c * Y;
    double p = c * r + s * s_;
    double q = -s * r + c * s_;
    double ud = c * vx + s * vy + omega * v;
    double vd = -s * vx + c * vy - omega * u;
    double pd = c * rd + s * sd + omega * q;
    double qd = -s * rd + c * sd - omega * p;
    double alpha = xs[6], beta = xs[7], gamma = xs[8];
    if (trig(alpha, &ca, &sa) || trig(beta, &cb, &sb) || trig(gamma, &cg, &sg))
        return -1;
    double dx = ca * sb * cg + sa * sg;
    double dy = sa * sb * cg - ca * sg;
    double dz = cb * cg;
    double dwx = c * dx + s * dy;
    double dwy = -s * dx + c * dy;
    double nu = -asin(clip_unit(dwy));
    double mu = atan2(dwx, dz);
    double xc[12] = {u, v, xs[2] - ctr[2], p, q, ud, vd, xs[5], pd, qd, mu, nu};
    /* the law (the cos and sin of theta, alpha, beta, gamma are those above) */
    double err[12];
    for (int i = 0; i < 12; i++)
        err[i] = xc[i] - xc0[i];
    double mu_dot = -dot_n(k[0], err, 12), nu_dot = -dot_n(k[1], err, 12);
    if (attr_float(nom, A_A0, &a0))
        return -1;
    double a = a0 - dot_n(k[2], err, 12);
    double lead[3] = {0.0, 0.0, 0.0};
    if (tau_rate > 0.0) { /* CircleNominal.body_rate_derivatives(tau_c) */
        double W;
        if (attr_float(nom, A_OMEGA, &W) || attr_float(nom, A_MU0, &mu0) ||
            attr_float(nom, A_NU0, &nu0))
            return -1;
        double tc, ts, sm0, cm0, sn0, cn0; /* thrust_direction(tau_c) */
        if (trig(W * tau_c, &tc, &ts))
            return -1;
        if (trig(mu0, &cm0, &sm0) || trig(nu0, &cn0, &sn0))
            return -1;
        double tdx = tc * sm0 * cn0 + ts * sn0, tdy = ts * sm0 * cn0 - tc * sn0;
        double tdz = cm0 * cn0;
        double ddx = -W * tdy, ddy = W * tdx;
        double dddx = -W * W * tdx, dddy = -W * W * tdy;
        double m1 = 1.0 - tdy * tdy;
        double cgn = sqrt(0.0 < m1 ? m1 : 0.0); /* max(0.0, m1) */
        double sgn = -tdy;
        double gd = 0.0, gdd = 0.0, bd = 0.0, bdd = 0.0; /* set by divide() on success */
        if (divide(-ddy, cgn, &gd) || divide(gd * gd * sgn - dddy, cgn, &gdd))
            return -1;
        double n = tdx * tdx + tdz * tdz;
        if (divide(ddx * tdz, n, &bd) ||
            divide(dddx * tdz * n - ddx * tdz * 2.0 * tdx * ddx, n * n, &bdd))
            return -1;
        lead[0] = gdd;
        lead[1] = cgn * bdd - sgn * gd * bd;
        lead[2] = -sgn * bdd - cgn * gd * bd;
    }
    /* conversion.body_rates_from_w_rates(alpha, beta, gamma, mu, nu, mu', nu', theta, omega) */
    double cm, sm, cn, sn;
    if (trig(mu, &cm, &sm) || trig(nu, &cn, &sn))
        return -1;
    double wdx = sm * cn, wdy = -sn;
    double ddx = cm * cn * mu_dot - sm * sn * nu_dot - omega * wdy;
    double ddy = -cn * nu_dot + omega * wdx;
    double ddz = -sm * cn * mu_dot - cm * sn * nu_dot;
    double ox = c * ddx - s * ddy, oy = s * ddx + c * ddy, oz = ddz;
    double bx = ca * cb * ox + sa * cb * oy - sb * oz;
    double by = (ca * sb * sg - sa * cg) * ox + (sa * sb * sg + ca * cg) * oy + cb * sg * oz;
    double wx = -by, wy = bx;
    /* conversion.yaw_rate_hold(beta, gamma, wy, alpha_dot) */
    double wz = 0.0; /* set by divide() on success */
    if (divide(cos(beta) * alpha_dot - sin(gamma) * wy, cos(gamma), &wz))
        return -1;
    if (tau_rate > 0.0) {
        wx += tau_rate * lead[0];
        wy += tau_rate * lead[1];
        wz += tau_rate * lead[2];
    }
    if (attr_float(nom, A_RADIUS, &radius) || attr_float(nom, A_P0, &p0))
        return -1;
    double nx = ctr[0] + radius * c, ny = ctr[1] + radius * s, cz = ctr[2];
    double nr = p0 * c, ns = p0 * s;
    double res[19] = {wx,         wy,         wz,         a,           nx,
                      ny,         cz,         nr,         ns,          xs[0] - nx,
                      xs[1] - ny, xs[2] - cz, xs[9] - nr, xs[10] - ns, err[0],
                      err[1],     err[2],     err[3],     err[4]};
    memcpy(out, res, sizeof res);
    return 0;
}

static PyObject *circle_law(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 8) {
        PyErr_Format(PyExc_TypeError, "circle_law takes 8 arguments, got %zd", nargs);
        return NULL;
    }
    double xs[NX], out[19];
    Law w;
    if (read_floats(args[0], xs, NX, "xs") || read_law(args[3], args[4], args[5], args[6], &w))
        return NULL;
    double tau_c = PyFloat_AsDouble(args[1]);
    double alpha_dot = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred())
        return NULL;
    if (law_core(xs, tau_c, args[2], &w, alpha_dot, out))
        return NULL;
    return float_tuple(out, 19);
}

PyDoc_STRVAR(circle_step_doc,
             "circle_step(xs, ua, t0, t1, hist_t, hist_u, hover, pend, max_substep, g, L,\n"
             "            tau_rate, tau_thrust, mount_d, mount_itau, based, hold, tau_c, law)\n"
             "-> tuple\n\n"
             "_kernels_py.circle_step in C: propagate() (again without the pendulum if it\n"
             "falls), the hold, then circle_law() with law = (nom, center, xc0, kc,\n"
             "tau_rate, yaw_gain): the same 32 floats and the same exceptions.");

/* the last law tuple circle_step() read where none of its constants can change (a
   strong reference: its identity stays its own), and what it read */
static PyObject *last_law;
static Law last_w;
static double last_yaw;

/* an exact tuple of n exact floats (nothing in it can change) */
static int float_tuple_of(PyObject *obj, Py_ssize_t n) {
    if (!PyTuple_CheckExact(obj) || PyTuple_GET_SIZE(obj) != n)
        return 0;
    for (Py_ssize_t i = 0; i < n; i++)
        if (!PyFloat_CheckExact(PyTuple_GET_ITEM(obj, i)))
            return 0;
    return 1;
}

/* law's center, xc0, kc, tau_rate and yaw_gain are exact tuples and floats (the
   nominal, item 0, is read at every call) */
static int frozen_law(PyObject *law) {
    PyObject *kc = PyTuple_GET_ITEM(law, 3);
    if (!PyTuple_CheckExact(law) || !float_tuple_of(PyTuple_GET_ITEM(law, 1), 3) ||
        !float_tuple_of(PyTuple_GET_ITEM(law, 2), 12) || !PyTuple_CheckExact(kc) ||
        PyTuple_GET_SIZE(kc) != 3 || !PyFloat_CheckExact(PyTuple_GET_ITEM(law, 4)) ||
        !PyFloat_CheckExact(PyTuple_GET_ITEM(law, 5)))
        return 0;
    for (int i = 0; i < 3; i++)
        if (!float_tuple_of(PyTuple_GET_ITEM(kc, i), 12))
            return 0;
    return 1;
}

static PyObject *circle_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 19) {
        PyErr_Format(PyExc_TypeError, "circle_step takes 19 arguments, got %zd", nargs);
        return NULL;
    }
    double x[NX], u[NU], x0[NX], u0[NU];
    Prop p;
    if (read_prop(args, x, u, &p))
        return NULL;
    int hold = PyObject_IsTrue(args[16]);
    if (hold < 0)
        return NULL;
    PyObject *law = args[18];
    if (!PyTuple_Check(law) || PyTuple_GET_SIZE(law) != 6) {
        PyErr_SetString(PyExc_TypeError,
                        "law must be a tuple (nom, center, xc0, kc, tau_rate, yaw_gain)");
        return NULL;
    }
    Law w;
    double tau_c, yaw_gain;
    if (law == last_law) { /* (read before, and nothing in it can change) */
        w = last_w;
        yaw_gain = last_yaw;
        tau_c = PyFloat_AsDouble(args[17]);
        if (PyErr_Occurred())
            return NULL;
    } else {
        if (read_law(PyTuple_GET_ITEM(law, 1), PyTuple_GET_ITEM(law, 2),
                     PyTuple_GET_ITEM(law, 3), PyTuple_GET_ITEM(law, 4), &w))
            return NULL;
        tau_c = PyFloat_AsDouble(args[17]);
        yaw_gain = PyFloat_AsDouble(PyTuple_GET_ITEM(law, 5));
        if (PyErr_Occurred())
            return NULL;
        if (frozen_law(law)) {
            Py_XSETREF(last_law, Py_NewRef(law));
            last_w = w;
            last_yaw = yaw_gain;
        }
    }
    memcpy(x0, x, sizeof x0);
    memcpy(u0, u, sizeof u0);
    if (run_prop(&p, x, u)) {
        if (!PyErr_ExceptionMatches(PyExc_ValueError) &&
            !PyErr_ExceptionMatches(PyExc_ZeroDivisionError))
            return NULL;
        PyErr_Clear(); /* the pendulum fell on the way: the vehicle alone */
        memcpy(x, x0, sizeof x);
        memcpy(u, u0, sizeof u);
        p.m.pend = p.m.based = 0;
        if (run_prop(&p, x, u))
            return NULL;
    }
    if (hold) {
        x[0] = x0[0], x[1] = x0[1], x[2] = x0[2];
        x[3] = x[4] = x[5] = 0.0;
    }
    double r[19], out[32];
    if (law_core(x, tau_c, PyTuple_GET_ITEM(law, 0), &w, -yaw_gain * x[6], r))
        return NULL;
    memcpy(out, r, 4 * sizeof(double));
    memcpy(out + 4, x, NX * sizeof(double));
    memcpy(out + 4 + NX, r + 9, 10 * sizeof(double));
    memcpy(out + 4 + NX + 10, r + 4, 5 * sizeof(double));
    return float_tuple(out, 32);
}

/* --- an accepted sample: PendulumController.observe_values with Observer.update ------- */

/* the attribute names observe() reads and writes (interned at import) */
static PyObject *n_run, *n_stamp_offset, *n_c_gate, *n_observer, *n_t, *n_last_sample,
    *n_t_step, *n_max_horizon, *n_x, *n_ua, *n_pendulum_valid, *n_c_model, *n_hist_t, *n_hist_u,
    *n_max_substep, *n_hold, *n_dvz, *n_dt_update, *n_meas, *n_seen, *n_last_seen, *n_on_ground,
    *n_estimate, *n_learn_from, *n_ground_check, *n_learn_thrust;

/* the controller's gate constants (PendulumController._c_gate) and the observer's model
   constants (Observer._c_model), in these orders */
enum { G_MAXP, G_LEAD, G_TIMEOUT, G_PJ, G_V, G_AJ, G_W, G_D, G_ELL, G_L, G_TOL, N_GATE };
enum {
    M_LIM2, M_HOVER, M_G, M_L, M_TR, M_TT, M_D, M_ITAU, M_BASED, M_GAIN, M_GAINV, N_MODEL
};

static Plain plain_ctl, plain_obs;
/* the names, in the orders of C_* and O_* */
enum {
    C_RUN, C_STAMP_OFFSET, C_C_GATE, C_OBSERVER, C_LAST_SAMPLE, C_T_STEP, C_MEAS, C_SEEN,
    C_LAST_SEEN, C_ON_GROUND, C_ESTIMATE, C_LEARN_FROM, N_CTL
};
enum {
    O_T, O_MAX_HORIZON, O_C_MODEL, O_X, O_PENDULUM_VALID, O_HIST_T, O_HIST_U, O_UA,
    O_MAX_SUBSTEP, O_HOLD, O_DVZ, O_DT_UPDATE, N_OBS
};
static PyObject **ctl_names[N_CTL] = {&n_run, &n_stamp_offset, &n_c_gate, &n_observer,
                                      &n_last_sample, &n_t_step, &n_meas, &n_seen,
                                      &n_last_seen, &n_on_ground, &n_estimate, &n_learn_from};
static PyObject **obs_names[N_OBS] = {&n_t, &n_max_horizon, &n_c_model, &n_x,
                                      &n_pendulum_valid, &n_hist_t, &n_hist_u, &n_ua,
                                      &n_max_substep, &n_hold, &n_dvz, &n_dt_update};

/* in's attribute i as a double: 1 if it is an exact float, 0 if not (the Python decides),
   -1 with an exception */
static int float_attr(const Inst *in, int i, double *out) {
    PyObject *v = get(in, i);
    if (v == NULL)
        return -1;
    int ok = PyFloat_CheckExact(v);
    if (ok)
        *out = PyFloat_AS_DOUBLE(v);
    Py_DECREF(v);
    return ok;
}

/* in's attribute i = v (a new reference, stolen); -1 with an exception */
static int put_new(const Inst *in, int i, PyObject *v) {
    if (v == NULL)
        return -1;
    int r = put(in, i, v);
    Py_DECREF(v);
    return r;
}

/* The values observe() stores take their new floats in place where nobody can tell it
   from new objects (and nothing is allocated or freed): where in is reached directly (a
   slot or a dict entry) and the value there is referenced only from there (and by held,
   our own reference, if it is held): an exact float, or an exact list or tuple of n
   exact floats each referenced only by it. */

/* in's attribute i, borrowed, where in is reached directly; else NULL (-1 in *err with an
   exception) */
static PyObject *current(const Inst *in, int i, int *err) {
    *err = 0;
    if (in->off == NULL)
        return NULL;
    if (in->off[i] > 0)
        return *(PyObject **)((char *)in->obj + in->off[i]);
    PyObject *cur = PyDict_GetItemWithError(in->dict, *in->names[i]);
    if (cur == NULL && PyErr_Occurred())
        *err = -1;
    return cur;
}

/* in's attribute i set to the n floats v, a tuple (tuple true) or a list: in place as
   above, else new; the object stored in *out (a new reference) unless out is NULL. -1
   with an exception. */
static int put_floats(const Inst *in, int i, const double *v, Py_ssize_t n, PyObject *held,
                      int tuple, PyObject **out) {
    int err;
    PyObject *cur = current(in, i, &err);
    if (err)
        return -1;
    if (cur != NULL && Py_REFCNT(cur) == 1 + (cur == held) &&
        (tuple ? PyTuple_CheckExact(cur) && PyTuple_GET_SIZE(cur) == n
               : PyList_CheckExact(cur) && PyList_GET_SIZE(cur) == n)) {
        PyObject **items = tuple ? ((PyTupleObject *)cur)->ob_item : ((PyListObject *)cur)->ob_item;
        Py_ssize_t k = 0;
        while (k < n && PyFloat_CheckExact(items[k]) && Py_REFCNT(items[k]) == 1)
            k++;
        if (k == n) {
            for (k = 0; k < n; k++)
                ((PyFloatObject *)items[k])->ob_fval = v[k];
            if (out != NULL)
                *out = Py_NewRef(cur);
            return 0;
        }
    }
    PyObject *obj = tuple ? float_tuple(v, n) : float_list(v, n);
    if (obj == NULL || put(in, i, obj) < 0) {
        Py_XDECREF(obj);
        return -1;
    }
    if (out != NULL)
        *out = obj;
    else
        Py_DECREF(obj);
    return 0;
}

/* in's attribute i set to the float v: in place as above, else a new float. -1 with an
   exception. */
static int put_float(const Inst *in, int i, double v) {
    int err;
    PyObject *cur = current(in, i, &err);
    if (err)
        return -1;
    if (cur != NULL && PyFloat_CheckExact(cur) && Py_REFCNT(cur) == 1) {
        ((PyFloatObject *)cur)->ob_fval = v;
        return 0;
    }
    return put_new(in, i, PyFloat_FromDouble(v));
}

PyDoc_STRVAR(observe_doc,
             "observe(controller, t, position, quaternion, marker) -> True or None\n\n"
             "PendulumController.observe_values for a sample it accepts, in C: its gates,\n"
             "measure(), Observer.update's update() and the bookkeeping of _taken (which\n"
             "it calls the controller's _ground_check or _learn_thrust for, as _taken does),\n"
             "on the controller's and its observer's attributes of those names (their\n"
             "constants from _c_gate and _c_model); the same floats. True: the sample is\n"
             "taken. None, nothing changed, for anything else (a refusal, the first sample,\n"
             "a re-initialisation, the end of a refused run, values that are not exact\n"
             "floats, a missing attribute): observe_values' Python, the twin, takes the\n"
             "sample then. Where the classes of the controller and the observer have\n"
             "the generic attribute access and each of these names a writable slot or no\n"
             "data descriptor, their slots and instance dicts are read and written\n"
             "directly (the same values).");

static PyObject *observe(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "observe takes 5 arguments, got %zd", nargs);
        return NULL;
    }
    PyObject *ctl = args[0];
    double p[3], q[4], mk[3];
    if (!PyFloat_CheckExact(args[1]) || !exact_tuple(args[2], 3, p) ||
        !exact_tuple(args[3], 4, q) || !exact_tuple(args[4], 3, mk))
        Py_RETURN_NONE;
    double t = PyFloat_AS_DOUBLE(args[1]);
    double qn = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if (!(isfinite(t) && isfinite(p[0] + p[1] + p[2]) && isfinite(qn) && qn > 1e-12))
        Py_RETURN_NONE; /* rejected: counted by the Python */
    /* owned references, released at the end */
    PyObject *obs = NULL, *gate = NULL, *model = NULL, *x0 = NULL,
             *valid = NULL, *ht = NULL, *hu = NULL, *res = NULL, *meas = NULL, *tobj = NULL;
    double gv[N_GATE], off, t_obs, last, ts, horizon, lim2 = 0.0;
    int k, committed = 0;
    Inst ci, oi;
    oi.dict = NULL;
    reach(ctl, &plain_ctl, ctl_names, N_CTL, &ci);
    PyObject *run = get(&ci, C_RUN);
    if (run == NULL)
        goto done;
    int quiet = PyLong_CheckExact(run) && PyLong_AsLong(run) == 0;
    Py_DECREF(run);
    if (!quiet) {
        PyErr_Clear();
        goto python; /* a refused run ends: the Python notes it */
    }
    gate = get(&ci, C_C_GATE);
    if (gate == NULL)
        goto done;
    if (!exact_tuple(gate, N_GATE, gv))
        goto python;
    if ((k = float_attr(&ci, C_STAMP_OFFSET, &off)) <= 0)
        goto fail_or_python;
    t += off;
    double mp = gv[G_MAXP];
    if (!(fabs(p[0]) <= mp && fabs(p[1]) <= mp && fabs(p[2]) <= mp))
        goto python;
    obs = get(&ci, C_OBSERVER);
    if (obs == NULL)
        goto done;
    reach(obs, &plain_obs, obs_names, N_OBS, &oi);
    if ((k = float_attr(&oi, O_T, &t_obs)) <= 0) /* None: the first sample initialises */
        goto fail_or_python;
    if ((k = float_attr(&ci, C_LAST_SAMPLE, &last)) <= 0)
        goto fail_or_python;
    if (t <= t_obs)
        goto python;
    if ((k = float_attr(&ci, C_T_STEP, &ts)) <= 0)
        goto fail_or_python;
    double clock = ts > t_obs ? ts : t_obs;
    if (t - clock > gv[G_LEAD] && clock > -INFINITY)
        goto python;
    if (t < ts - gv[G_TIMEOUT])
        goto python;
    if ((k = float_attr(&oi, O_MAX_HORIZON, &horizon)) <= 0)
        goto fail_or_python;
    if (t - t_obs > horizon)
        goto python; /* re-initialised */
    /* the observer's state and model */
    Prop pr;
    double xv[NX], uv[NU], x[NX], u[NU], v[8], dvz;
    int seen, pvalid;
    if ((model = get(&oi, O_C_MODEL)) == NULL ||
        (x0 = get(&oi, O_X)) == NULL ||
        (valid = get(&oi, O_PENDULUM_VALID)) == NULL)
        goto done;
    if (!PyTuple_CheckExact(model) || PyTuple_GET_SIZE(model) != N_MODEL ||
        !PyList_CheckExact(x0) || PyList_GET_SIZE(x0) != NX ||
        (valid != Py_True && valid != Py_False))
        goto python;
    PyObject **mv = PySequence_Fast_ITEMS(model);
    for (int i = 0; i < N_MODEL; i++)
        if (i != M_HOVER && i != M_BASED && i != M_GAIN && i != M_GAINV &&
            !PyFloat_CheckExact(mv[i]))
            goto python;
    if (mv[M_BASED] != Py_True && mv[M_BASED] != Py_False)
        goto python;
    int pend = 0;
    if (valid == Py_True) { /* Observer.update's pendulum check */
        PyObject *ro = PyList_GET_ITEM(x0, 9), *so = PyList_GET_ITEM(x0, 10);
        if (!PyFloat_CheckExact(ro) || !PyFloat_CheckExact(so))
            goto python;
        double r = PyFloat_AS_DOUBLE(ro), sv = PyFloat_AS_DOUBLE(so);
        lim2 = PyFloat_AS_DOUBLE(mv[M_LIM2]);
        pend = r * r + sv * sv < lim2;
    }
    /* the measurement (PendulumController._measure) */
    if (measure_core(p, q, mk, gv[G_D], gv[G_ELL], gv[G_L], gv[G_TOL], v, &seen))
        goto done;
    double gap = t - last;
    double lims[2] = {gv[G_PJ] + gv[G_V] * gap, gv[G_AJ] + gv[G_W] * gap};
    /* Observer.update: the propagation's arguments (read_prop's) */
    if ((ht = get(&oi, O_HIST_T)) == NULL ||
        (hu = get(&oi, O_HIST_U)) == NULL)
        goto done;
    if (!PyList_Check(ht) || !PyList_Check(hu) || PyList_GET_SIZE(ht) != PyList_GET_SIZE(hu)) {
        PyErr_SetString(PyExc_TypeError, "hist_t and hist_u must be lists of one length");
        goto done;
    }
    if (read_floats(x0, xv, NX, "xs") || read_floats(mv[M_HOVER], pr.hover, NU, "hover"))
        goto done;
    PyObject *ua = get(&oi, O_UA);
    if (ua == NULL)
        goto done;
    k = read_floats(ua, uv, NU, "ua");
    Py_DECREF(ua);
    if (k)
        goto done;
    if ((k = float_attr(&oi, O_MAX_SUBSTEP, &pr.max_sub)) <= 0)
        goto fail_or_python;
    PyObject *hold_o = get(&oi, O_HOLD);
    if (hold_o == NULL)
        goto done;
    int hold = PyObject_IsTrue(hold_o);
    Py_DECREF(hold_o);
    if (hold < 0)
        goto done;
    pr.ht = ht;
    pr.hu = hu;
    pr.t0 = t_obs;
    pr.t1 = t;
    pr.tr = PyFloat_AS_DOUBLE(mv[M_TR]);
    pr.tt = PyFloat_AS_DOUBLE(mv[M_TT]);
    Model m = {PyFloat_AS_DOUBLE(mv[M_G]), PyFloat_AS_DOUBLE(mv[M_L]),
               PyFloat_AS_DOUBLE(mv[M_D]), PyFloat_AS_DOUBLE(mv[M_ITAU]), pend,
               mv[M_BASED] == Py_True && pend};
    pr.m = m;
    k = correct_sample(&pr, xv, uv, v, seen, mv[M_GAIN], mv[M_GAINV], lims, hold, x, u,
                       &pvalid, &dvz);
    if (k < 0)
        goto done;
    if (k)
        goto python; /* refused: the Python counts it */
    /* accepted: the observer's new state (Observer.update), then _taken's bookkeeping */
    committed = 1;
    tobj = PyFloat_FromDouble(t);
    if (tobj == NULL)
        goto done;
    PyObject *sobj = seen ? Py_True : Py_False;
    if (put_floats(&oi, O_X, x, NX, x0, 0, NULL) || put_floats(&oi, O_UA, u, NU, NULL, 0, NULL) ||
        put(&oi, O_PENDULUM_VALID, pvalid ? Py_True : Py_False) || put_float(&oi, O_DVZ, dvz) ||
        put_float(&oi, O_DT_UPDATE, t - t_obs) || put(&oi, O_T, tobj) ||
        put_floats(&ci, C_MEAS, v, 8, NULL, 1, &meas) || put(&ci, C_SEEN, sobj) ||
        put(&ci, C_LAST_SAMPLE, tobj) || (seen && put(&ci, C_LAST_SEEN, tobj)))
        goto done;
    PyObject *flag = get(&ci, C_ON_GROUND);
    if (flag == NULL)
        goto done;
    k = PyObject_IsTrue(flag);
    Py_DECREF(flag);
    if (k < 0)
        goto done;
    PyObject *r = NULL;
    if (k) { /* self._ground_check(t, meas[2]) */
        PyObject *cargs[3] = {ctl, tobj, PyTuple_GET_ITEM(meas, 2)};
        r = PyObject_VectorcallMethod(n_ground_check, cargs,
                                      3 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    } else {
        flag = get(&ci, C_ESTIMATE);
        if (flag == NULL)
            goto done;
        k = PyObject_IsTrue(flag);
        Py_DECREF(flag);
        if (k > 0) { /* and t >= self._learn_from: self._learn_thrust() */
            PyObject *from = get(&ci, C_LEARN_FROM);
            k = from == NULL ? -1 : PyObject_RichCompareBool(tobj, from, Py_GE);
            Py_XDECREF(from);
        }
        if (k < 0)
            goto done;
        if (k)
            r = PyObject_VectorcallMethod(n_learn_thrust, &ctl,
                                          1 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
        else
            r = Py_NewRef(Py_None);
    }
    if (r == NULL)
        goto done;
    Py_DECREF(r);
    res = Py_NewRef(Py_True);
    goto done;
fail_or_python:
    if (k < 0)
        goto done;
python:
    res = Py_NewRef(Py_None);
done:
    if (res == NULL && !committed && PyErr_ExceptionMatches(PyExc_AttributeError)) {
        PyErr_Clear(); /* not the attributes of a PendulumController and an Observer */
        res = Py_NewRef(Py_None);
    }
    Py_XDECREF(ci.dict);
    Py_XDECREF(oi.dict);
    Py_XDECREF(obs);
    Py_XDECREF(gate);
    Py_XDECREF(model);
    Py_XDECREF(x0);
    Py_XDECREF(valid);
    Py_XDECREF(ht);
    Py_XDECREF(hu);
    Py_XDECREF(meas);
    Py_XDECREF(tobj);
    return res;
}

PyDoc_STRVAR(project_circle_doc,
             "project_circle(observer, t, tau_c, law) -> 32 floats or None\n\n"
             "Observer.project_circle's call of circle_step in C, on the observer's\n"
             "attributes (the model constants from _c_model): for an exact float t after\n"
             "the estimate's time (an exact float) by at most max_horizon, circle_step's\n"
             "32 floats; None, nothing changed, for anything else (the Python decides).");

static PyObject *project_circle(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "project_circle takes 4 arguments, got %zd", nargs);
        return NULL;
    }
    if (!PyFloat_CheckExact(args[1]))
        Py_RETURN_NONE;
    double t = PyFloat_AS_DOUBLE(args[1]), t0, horizon;
    PyObject *res = NULL, *t0o = NULL, *model = NULL, *x0 = NULL, *valid = NULL, *ua = NULL,
             *ht = NULL, *hu = NULL, *maxsub = NULL, *hold = NULL;
    Inst oi;
    reach(args[0], &plain_obs, obs_names, N_OBS, &oi);
    int k;
    if ((k = float_attr(&oi, O_T, &t0)) <= 0 ||
        (k = float_attr(&oi, O_MAX_HORIZON, &horizon)) <= 0)
        goto fail_or_python;
    if (!(t0 < t && t - t0 <= horizon))
        goto python; /* no span, or too long a one: project_with_input */
    if ((t0o = get(&oi, O_T)) == NULL || (model = get(&oi, O_C_MODEL)) == NULL ||
        (x0 = get(&oi, O_X)) == NULL || (valid = get(&oi, O_PENDULUM_VALID)) == NULL ||
        (ua = get(&oi, O_UA)) == NULL || (ht = get(&oi, O_HIST_T)) == NULL ||
        (hu = get(&oi, O_HIST_U)) == NULL || (maxsub = get(&oi, O_MAX_SUBSTEP)) == NULL ||
        (hold = get(&oi, O_HOLD)) == NULL)
        goto done;
    if (!PyTuple_CheckExact(model) || PyTuple_GET_SIZE(model) != N_MODEL)
        goto python;
    PyObject **mv = ((PyTupleObject *)model)->ob_item;
    /* the pendulum if valid and r^2 + s^2 < _pend_limit2 (_pendulum_ok) */
    int pend = PyObject_IsTrue(valid);
    if (pend < 0)
        goto done;
    if (pend) {
        double xv[NX];
        if (!PyFloat_CheckExact(mv[M_LIM2]) || read_floats(x0, xv, NX, "xs") < 0) {
            PyErr_Clear(); /* (the Python raises its own) */
            goto python;
        }
        pend = xv[9] * xv[9] + xv[10] * xv[10] < PyFloat_AS_DOUBLE(mv[M_LIM2]);
    }
    PyObject *a[19] = {x0,        ua,        t0o,       args[1],    ht,        hu,
                       mv[M_HOVER], pend ? Py_True : Py_False, maxsub, mv[M_G], mv[M_L],
                       mv[M_TR],  mv[M_TT],  mv[M_D],   mv[M_ITAU], mv[M_BASED], hold,
                       args[2],   args[3]};
    res = circle_step(self, a, 19);
    goto done;
fail_or_python:
    if (k < 0)
        goto done;
python:
    res = Py_NewRef(Py_None);
done:
    Py_XDECREF(oi.dict);
    Py_XDECREF(t0o);
    Py_XDECREF(model);
    Py_XDECREF(x0);
    Py_XDECREF(valid);
    Py_XDECREF(ua);
    Py_XDECREF(ht);
    Py_XDECREF(hu);
    Py_XDECREF(maxsub);
    Py_XDECREF(hold);
    return res;
}

PyDoc_STRVAR(observe_capture_doc,
             "observe_capture(controller, capture) -> True or None\n\n"
             "observe() of a decoded capture (time_usec, position, quaternion, marker,\n"
             "quality): the sample at time_usec * 1e-6 [s], its marker NaN where quality is\n"
             "0. True: taken; None, nothing changed: the Python takes the capture (as for\n"
             "observe; also for a capture that is not an exact tuple of five with an int\n"
             "time_usec).");

static PyObject *nan3; /* (nan, nan, nan): the marker of a capture of quality 0 */

static PyObject *observe_capture(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_Format(PyExc_TypeError, "observe_capture takes 2 arguments, got %zd", nargs);
        return NULL;
    }
    PyObject *cap = args[1];
    if (!PyTuple_CheckExact(cap) || PyTuple_GET_SIZE(cap) != 5 ||
        !PyLong_CheckExact(PyTuple_GET_ITEM(cap, 0)))
        Py_RETURN_NONE;
    double us = PyLong_AsDouble(PyTuple_GET_ITEM(cap, 0));
    if (us == -1.0 && PyErr_Occurred()) {
        PyErr_Clear(); /* (the Python raises its own) */
        Py_RETURN_NONE;
    }
    int good = PyObject_IsTrue(PyTuple_GET_ITEM(cap, 4));
    if (good < 0)
        return NULL;
    PyObject *ts = PyFloat_FromDouble(us * 1e-6); /* (usec * 1e-6 of an int: the same) */
    if (ts == NULL)
        return NULL;
    PyObject *a[5] = {args[0], ts, PyTuple_GET_ITEM(cap, 1), PyTuple_GET_ITEM(cap, 2),
                      good ? PyTuple_GET_ITEM(cap, 3) : nan3};
    PyObject *res = observe(self, a, 5);
    Py_DECREF(ts);
    return res;
}

PyDoc_STRVAR(record_doc,
             "record(hist_t, hist_u, t_apply, inputs, limit) -> True or None\n\n"
             "Observer.record_command's usual command in C: hist_t, hist_u lists of one\n"
             "length under limit (no trim due), t_apply an exact float not before\n"
             "hist_t[-1] (an exact float), inputs an exact tuple of four exact floats:\n"
             "t_apply appended to hist_t and a new tuple of the four to hist_u, True.\n"
             "None, nothing changed, for anything else (the Python, its twin, decides).");

static PyObject *record(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "record takes 5 arguments, got %zd", nargs);
        return NULL;
    }
    PyObject *ht = args[0], *hu = args[1], *ta = args[2], *in = args[3];
    Py_ssize_t limit = PyLong_AsSsize_t(args[4]);
    if (limit == -1 && PyErr_Occurred())
        return NULL;
    if (!PyList_CheckExact(ht) || !PyList_CheckExact(hu) || !PyFloat_CheckExact(ta) ||
        !PyTuple_CheckExact(in) || PyTuple_GET_SIZE(in) != NU)
        Py_RETURN_NONE;
    Py_ssize_t n = PyList_GET_SIZE(ht);
    if (n != PyList_GET_SIZE(hu) || n + 1 > limit) /* (the trim: the Python) */
        Py_RETURN_NONE;
    for (int i = 0; i < NU; i++)
        if (!PyFloat_CheckExact(PyTuple_GET_ITEM(in, i)))
            Py_RETURN_NONE;
    if (n) {
        PyObject *last = PyList_GET_ITEM(ht, n - 1);
        if (!PyFloat_CheckExact(last) || PyFloat_AS_DOUBLE(ta) < PyFloat_AS_DOUBLE(last))
            Py_RETURN_NONE; /* out of order: the Python raises */
    }
    /* (float() of an exact float is that float: the same objects as the Python's) */
    PyObject *u = PyTuple_Pack(NU, PyTuple_GET_ITEM(in, 0), PyTuple_GET_ITEM(in, 1),
                               PyTuple_GET_ITEM(in, 2), PyTuple_GET_ITEM(in, 3));
    if (u == NULL)
        return NULL;
    if (PyList_Append(ht, ta) < 0) {
        Py_DECREF(u);
        return NULL;
    }
    int r = PyList_Append(hu, u);
    Py_DECREF(u);
    if (r < 0) { /* (both lists, or neither) */
        PyList_SetSlice(ht, n, n + 1, NULL);
        return NULL;
    }
    Py_RETURN_TRUE;
}

/* --- a row of tracking errors (controllers/_kernels_py.py track_row) --- */

PyDoc_STRVAR(track_row_doc,
             "track_row(dst, k, t, out, ip, ir, L, nominal, dropped, on_vehicle, held, mode,\n"
             "          engaged, circling, vmode, failsafe, est, cmd, inputs) -> None\n\n"
             "One row of tracking errors as doubles into the writable buffer dst from byte\n"
             "k on: t, the float64 outputs out, the flags and the nominal's errors, in\n"
             "O and in the frame C turned by eta, then est, cmd and inputs (see the twin).");

#define ROW_HEAD 9 /* dropped .. failsafe, the height among them */
#define ROW_MAX 256

/* the doubles of a float sequence after row[*n] (its length checked against the room) */
static int row_floats(PyObject *obj, double *row, Py_ssize_t *n, const char *what) {
    Py_ssize_t len = PyObject_Length(obj);
    if (len < 0)
        return -1;
    if (*n + len > ROW_MAX) {
        PyErr_Format(PyExc_ValueError, "track_row: %s makes the row over %d values", what,
                     ROW_MAX);
        return -1;
    }
    if (read_floats(obj, row + *n, len, what) < 0)
        return -1;
    *n += len;
    return 0;
}

static PyObject *track_row(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 19) {
        PyErr_Format(PyExc_TypeError, "track_row takes 19 arguments, got %zd", nargs);
        return NULL;
    }
    double row[ROW_MAX], nom[6];
    Py_ssize_t k = PyLong_AsSsize_t(args[1]), ip = PyLong_AsSsize_t(args[4]);
    Py_ssize_t ir = PyLong_AsSsize_t(args[5]);
    double t = PyFloat_AsDouble(args[2]), L = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred() || read_floats(args[7], nom, 6, "track_row: nominal") < 0)
        return NULL;
    Py_buffer ob;
    if (PyObject_GetBuffer(args[3], &ob, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    Py_ssize_t n_out = ob.len / 8;
    if (ob.itemsize != 8 || ob.format == NULL || strcmp(ob.format, "d") != 0 ||
        n_out + 1 + ROW_HEAD + 16 > ROW_MAX || ip < 0 || ip + 3 > n_out || ir < 0 ||
        ir + 2 > n_out) {
        PyBuffer_Release(&ob);
        PyErr_SetString(PyExc_ValueError,
                        "track_row: out must be float64 outputs holding x, y, z at ip and "
                        "r, s at ir");
        return NULL;
    }
    const double *o = (const double *)ob.buf;
    double x = o[ip], y = o[ip + 1], z = o[ip + 2], r = o[ir], s = o[ir + 1];
    row[0] = t;
    memcpy(row + 1, o, (size_t)n_out * sizeof(double));
    PyBuffer_Release(&ob);
    Py_ssize_t n = 1 + n_out;
    /* the flags as float() takes them (struct's 'd'), the height second */
    for (int i = 0; i < ROW_HEAD - 1; i++) {
        double v = PyFloat_AsDouble(args[8 + i]);
        if (v == -1.0 && PyErr_Occurred())
            return NULL;
        row[n + (i ? i + 1 : 0)] = v;
    }
    int on = PyObject_IsTrue(args[9]);
    if (on < 0)
        return NULL;
    double ex = x - nom[0], ey = y - nom[1], ez = z - nom[2];
    double er = on ? r - nom[3] : Py_NAN, es = on ? s - nom[4] : Py_NAN;
    double ce, se, eta = nom[5];
    if (trig(eta, &ce, &se) < 0)
        return NULL;
    double h2 = L * L - r * r - s * s;
    row[n + 1] = sqrt(h2 < 0.0 ? 0.0 : h2);
    n += ROW_HEAD;
    double tail[16] = {eta,
                       nom[0],
                       nom[1],
                       nom[2],
                       nom[3],
                       nom[4],
                       ex,
                       ey,
                       ez,
                       er,
                       es,
                       ce * ex + se * ey,
                       -se * ex + ce * ey,
                       ez,
                       ce * er + se * es,
                       -se * er + ce * es};
    memcpy(row + n, tail, sizeof tail);
    n += 16;
    if (row_floats(args[16], row, &n, "est") < 0 || row_floats(args[17], row, &n, "cmd") < 0 ||
        row_floats(args[18], row, &n, "inputs") < 0)
        return NULL;
    Py_buffer db;
    if (PyObject_GetBuffer(args[0], &db, PyBUF_WRITABLE) < 0)
        return NULL;
    Py_ssize_t bytes = n * (Py_ssize_t)sizeof(double);
    if (k < 0 || k > db.len - bytes) {
        PyErr_Format(PyExc_ValueError, "track_row: a row of %zd bytes at %zd overruns %zd",
                     bytes, k, db.len);
        PyBuffer_Release(&db);
        return NULL;
    }
    memcpy((char *)db.buf + k, row, (size_t)bytes);
    PyBuffer_Release(&db);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"record", (PyCFunction)(void (*)(void))record, METH_FASTCALL, record_doc},
    {"propagate", (PyCFunction)(void (*)(void))propagate, METH_FASTCALL, propagate_doc},
    {"correct", (PyCFunction)(void (*)(void))correct, METH_FASTCALL, correct_doc},
    {"update", (PyCFunction)(void (*)(void))update, METH_FASTCALL, update_doc},
    {"measure", (PyCFunction)(void (*)(void))measure, METH_FASTCALL, measure_doc},
    {"circle_law", (PyCFunction)(void (*)(void))circle_law, METH_FASTCALL, circle_law_doc},
    {"circle_step", (PyCFunction)(void (*)(void))circle_step, METH_FASTCALL, circle_step_doc},
    {"observe", (PyCFunction)(void (*)(void))observe, METH_FASTCALL, observe_doc},
    {"observe_capture", (PyCFunction)(void (*)(void))observe_capture, METH_FASTCALL,
     observe_capture_doc},
    {"project_circle", (PyCFunction)(void (*)(void))project_circle, METH_FASTCALL,
     project_circle_doc},
    {"track_row", (PyCFunction)(void (*)(void))track_row, METH_FASTCALL, track_row_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "The observer's RK2 propagation in C (see controllers/observer.py).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    PyObject **names[] = {&n_omega, &n_a0, &n_mu0, &n_nu0, &n_radius, &n_p0, &n_run,
                          &n_stamp_offset, &n_c_gate, &n_observer, &n_t, &n_last_sample,
                          &n_t_step, &n_max_horizon, &n_x, &n_ua, &n_pendulum_valid,
                          &n_c_model, &n_hist_t, &n_hist_u, &n_max_substep, &n_hold, &n_dvz,
                          &n_dt_update, &n_meas, &n_seen, &n_last_seen, &n_on_ground,
                          &n_estimate, &n_learn_from, &n_ground_check, &n_learn_thrust};
    const char *texts[] = {"omega", "a0", "mu0", "nu0", "radius", "p0", "_run",
                           "_stamp_offset", "_c_gate", "observer", "t", "_last_sample",
                           "_t_step", "max_horizon", "_x", "_ua", "pendulum_valid",
                           "_c_model", "_hist_t", "_hist_u", "max_substep", "hold", "dvz",
                           "dt_update", "_meas", "_seen", "_last_seen", "_on_ground",
                           "_estimate", "_learn_from", "_ground_check", "_learn_thrust"};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if ((*names[i] = PyUnicode_InternFromString(texts[i])) == NULL)
            return NULL;
    if ((nan3 = Py_BuildValue("(ddd)", Py_NAN, Py_NAN, Py_NAN)) == NULL)
        return NULL;
    return PyModule_Create(&module);
}
