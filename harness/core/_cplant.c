/*
 * flypend.harness.core._cplant: the plant's step in C (an optional speed-up).
 *
 * step_read() is FmuPlant.step_read's usual path (harness/core/plant.py): one
 * fmi2DoStep and, if it returned fmi2OK, one fmi2GetReal of the outputs into the
 * plant's own buffer, through the FMU's own function pointers: the same two FMI calls
 * with the same arguments as the ctypes path, without ctypes' set-up of each call.
 * Every other status goes back to the Python path, which handles it (a terminating
 * drop, an error with the FMU's log). set_real() is FmuPlant.set_command's: the
 * values into the plant's buffer, then one fmi2SetReal. tests/harness/
 * test_harness_plant_step.py compares both paths.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h>
#include <string.h>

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

static PyMethodDef methods[] = {
    {"set_real", (PyCFunction)(void (*)(void))set_real, METH_FASTCALL, set_real_doc},
    {"step_read", (PyCFunction)(void (*)(void))step_read, METH_FASTCALL, step_read_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cplant", "The plant's step in C (see harness/core/plant.py).", -1,
    methods,
};

PyMODINIT_FUNC PyInit__cplant(void) { return PyModule_Create(&module); }
