/*
 * flypend.harness.core._cplant: the plant's step in C (an optional speed-up).
 *
 * step_read() is FmuPlant.step_read's usual path (harness/core/plant.py): one
 * fmi2DoStep and, if it returned fmi2OK, one fmi2GetReal of the outputs into the
 * plant's own buffer, through the FMU's own function pointers: the same two FMI calls
 * with the same arguments as the ctypes path, without ctypes' set-up of each call.
 * Every other status goes back to the Python path, which handles it (a terminating
 * drop, an error with the FMU's log). set_real() is FmuPlant.set_command's: the
 * values into the plant's buffer, then one fmi2SetReal. step() is step_read's whole
 * usual path on the FmuPlant itself (its _cstep addresses, _terminated and _time
 * read, _time set), so that the vehicle side's loop steps the plant without a Python
 * frame. tests/harness/test_harness_plant_step.py compares both paths.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <stddef.h>
#include <string.h>

#include "_slots.h" /* controllers/ */

typedef int (*do_step_t)(void *, double, double, int);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);

/* a non-null address given as an int; NULL with an exception otherwise */
static void *address(PyObject *obj) {
    void *p = PyLong_AsVoidPtr(obj);
    if (p == NULL && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "step_read: a null address");
    return p;
}

PyDoc_STRVAR(step_read_doc,
             "step_read(do_step, get_real, component, vr, n, buf, t, h) -> None or (int, int)\n\n"
             "fmi2DoStep(component, t, h, fmi2True) and, if it returned fmi2OK (0),\n"
             "fmi2GetReal(component, vr, n, buf), the addresses given as ints and t, h\n"
             "[s] as floats. None if DoStep returned fmi2OK and GetReal fmi2OK or\n"
             "fmi2Warning; else both statuses (the second -1 if GetReal was not called).");

static PyObject *step_read(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 8) {
        PyErr_Format(PyExc_TypeError, "step_read takes 8 arguments, got %zd", nargs);
        return NULL;
    }
    void *fs = address(args[0]), *fg = fs ? address(args[1]) : NULL;
    void *c = fg ? address(args[2]) : NULL, *vr = c ? address(args[3]) : NULL;
    void *buf = vr ? address(args[5]) : NULL;
    if (buf == NULL)
        return NULL;
    size_t n = PyLong_AsSize_t(args[4]);
    if (n == (size_t)-1 && PyErr_Occurred())
        return NULL;
    if (!PyFloat_CheckExact(args[6]) || !PyFloat_CheckExact(args[7])) {
        PyErr_SetString(PyExc_TypeError, "step_read: t and h must be floats");
        return NULL;
    }
    do_step_t do_step;
    get_real_t get_real;
    memcpy(&do_step, &fs, sizeof do_step);
    memcpy(&get_real, &fg, sizeof get_real);
    int s1 = do_step(c, PyFloat_AS_DOUBLE(args[6]), PyFloat_AS_DOUBLE(args[7]), 1);
    int s2 = -1;
    if (s1 == 0) {
        s2 = get_real(c, (const unsigned int *)vr, n, (double *)buf);
        if (s2 == 0 || s2 == 1)
            Py_RETURN_NONE;
    }
    return Py_BuildValue("(ii)", s1, s2);
}

PyDoc_STRVAR(set_real_doc,
             "set_real(set_real, component, vr, buf, *values) -> int\n\n"
             "The values (floats, as ctypes converts them) into the double buffer at buf,\n"
             "then fmi2SetReal(component, vr, len(values), buf), the addresses given as\n"
             "ints; its status.");

static PyObject *set_real(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs < 4 || nargs > 4 + 16) {
        PyErr_Format(PyExc_TypeError, "set_real takes 4 arguments and 0 to 16 values, got %zd",
                     nargs);
        return NULL;
    }
    void *fs = address(args[0]), *c = fs ? address(args[1]) : NULL;
    void *vr = c ? address(args[2]) : NULL, *buf = vr ? address(args[3]) : NULL;
    if (buf == NULL)
        return NULL;
    size_t n = (size_t)(nargs - 4);
    double *b = (double *)buf;
    for (size_t i = 0; i < n; i++) { /* stored one by one, as the ctypes path does */
        double v = PyFloat_AsDouble(args[4 + i]);
        if (v == -1.0 && PyErr_Occurred())
            return NULL;
        b[i] = v;
    }
    set_real_t set;
    memcpy(&set, &fs, sizeof set);
    return PyLong_FromLong(set(c, (const unsigned int *)vr, n, (const double *)buf));
}

static PyObject *s_cstep, *s_terminated, *s_time;

/* The plant's attributes straight from its slots and __dict__ where that is what attribute
   access gives (controllers/_slots.h: an FmuPlant's __slots__ entries), else the generic
   access. */
enum { A_TERMINATED, A_TIME, A_CSTEP, N_ATTR };
static PyObject **plant_names[N_ATTR] = {&s_terminated, &s_time, &s_cstep};
static Plain plain_plant;

/* the last _cstep tuple read (a strong reference: its identity stays its own) and the
   addresses and count it gave */
static PyObject *last_cs;
static void *last_fs, *last_fg, *last_c, *last_vr, *last_buf;
static size_t last_n;

PyDoc_STRVAR(step_doc,
             "step(plant, t) -> True, False, None or (int, int)\n\n"
             "FmuPlant.step_read(t)'s C path on the plant itself: with plant._cstep a tuple\n"
             "(do_step, get_real, component, vr, n, buf), plant._terminated false, t a float\n"
             "and h = t - plant._time > 0: step_read(*plant._cstep, plant._time, h) and, if\n"
             "both calls were fine, plant._time = t and True. False (nothing called) if t is\n"
             "not after plant._time, None (nothing called) for anything else the ctypes path\n"
             "must do (FmuPlant.finish_step), else both statuses.");

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 2) {
        PyErr_Format(PyExc_TypeError, "step takes 2 arguments, got %zd", nargs);
        return NULL;
    }
    PyObject *plant = args[0], *tobj = args[1], *res = NULL;
    if (!PyFloat_CheckExact(tobj))
        Py_RETURN_NONE;
    Inst pl;
    reach(plant, &plain_plant, plant_names, N_ATTR, &pl);
    PyObject *term = get(&pl, A_TERMINATED);
    if (term == NULL)
        goto done;
    int terminated = PyObject_IsTrue(term);
    Py_DECREF(term);
    if (terminated < 0)
        goto done;
    if (terminated) {
        res = Py_NewRef(Py_None);
        goto done;
    }
    PyObject *tm = get(&pl, A_TIME);
    if (tm == NULL)
        goto done;
    if (!PyFloat_Check(tm)) {
        Py_DECREF(tm);
        res = Py_NewRef(Py_None);
        goto done;
    }
    double t0 = PyFloat_AS_DOUBLE(tm), h = PyFloat_AS_DOUBLE(tobj) - t0;
    Py_DECREF(tm);
    if (!(h > 0.0)) { /* not after the plant's time: nothing to step to */
        res = Py_NewRef(Py_False);
        goto done;
    }
    PyObject *cs = get(&pl, A_CSTEP);
    if (cs == NULL)
        goto done;
    if (cs == Py_None) {
        Py_DECREF(cs);
        res = Py_NewRef(Py_None);
        goto done;
    }
    if (!PyTuple_CheckExact(cs) || PyTuple_GET_SIZE(cs) != 6) {
        Py_DECREF(cs);
        PyErr_SetString(PyExc_TypeError, "step: plant._cstep must be None or a tuple of 6");
        goto done;
    }
    if (cs != last_cs) { /* (a tuple's items never change: its addresses read once) */
        PyObject *const *a = &PyTuple_GET_ITEM(cs, 0);
        void *fs = address(a[0]), *fg = fs ? address(a[1]) : NULL;
        void *c = fg ? address(a[2]) : NULL, *vr = c ? address(a[3]) : NULL;
        void *buf = vr ? address(a[5]) : NULL;
        size_t n = buf ? PyLong_AsSize_t(a[4]) : (size_t)-1;
        if (buf == NULL || (n == (size_t)-1 && PyErr_Occurred())) {
            Py_DECREF(cs);
            goto done;
        }
        Py_XSETREF(last_cs, Py_NewRef(cs));
        last_fs = fs, last_fg = fg, last_c = c, last_vr = vr, last_buf = buf, last_n = n;
    }
    Py_DECREF(cs); /* (last_cs holds it; the addresses stay the plant's) */
    void *fs = last_fs, *fg = last_fg, *c = last_c, *vr = last_vr, *buf = last_buf;
    size_t n = last_n;
    do_step_t do_step;
    get_real_t get_real;
    memcpy(&do_step, &fs, sizeof do_step);
    memcpy(&get_real, &fg, sizeof get_real);
    int s1 = do_step(c, t0, h, 1), s2 = -1;
    if (s1 == 0) {
        s2 = get_real(c, (const unsigned int *)vr, n, (double *)buf);
        if (s2 == 0 || s2 == 1) {
            if (put(&pl, A_TIME, tobj) < 0)
                goto done;
            res = Py_NewRef(Py_True);
            goto done;
        }
    }
    res = Py_BuildValue("(ii)", s1, s2);
done:
    Py_XDECREF(pl.dict);
    return res;
}

static PyMethodDef methods[] = {
    {"set_real", (PyCFunction)(void (*)(void))set_real, METH_FASTCALL, set_real_doc},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, step_doc},
    {"step_read", (PyCFunction)(void (*)(void))step_read, METH_FASTCALL, step_read_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cplant", "The plant's step in C (see harness/core/plant.py).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__cplant(void) {
    if ((s_cstep = PyUnicode_InternFromString("_cstep")) == NULL ||
        (s_terminated = PyUnicode_InternFromString("_terminated")) == NULL ||
        (s_time = PyUnicode_InternFromString("_time")) == NULL)
        return NULL;
    return PyModule_Create(&module);
}
