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
 *
 * advance() is VehicleSide.advance_to's inline loop (harness/core/vehicle_side.py, its
 * Python twin and fallback): the same events in the same order with the same floats.
 * The plant's step, the motion capture's steps, NodeDriver's uplink, in_flight and
 * actuate, the tick and FmuPlant.set_command's C path run here; everything rare or
 * overridden (the peer's arrivals and tick, the vehicle node, the hand, telemetry and
 * heartbeats, a drop, the recorder, a driver's own methods) is called back in Python.
 * What changes per event is read at each use, as the Python loop reads it: the side's
 * state in its __slots__ (at their offsets), the channels' next_t in their C member.
 * tests/harness/test_harness_vehicle_loop.py compares it with the Python loops.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "_attr.h"  /* link/ */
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

/* step() on plant and t (a new reference; NULL with an exception) */
static PyObject *step_impl(PyObject *plant, PyObject *tobj) {
    PyObject *res = NULL;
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

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 2) {
        PyErr_Format(PyExc_TypeError, "step takes 2 arguments, got %zd", nargs);
        return NULL;
    }
    return step_impl(args[0], args[1]);
}

/* --- the vehicle side's event loop ------------------------------------------------------ */

/* the names the loop reads, writes and calls (interned at import) */
#define NAMES(X)                                                                           \
    X(flying) X(_plant_t0) X(plant_steps) X(held) X(dropped_at) X(_outv) X(_samples_left)  \
    X(inputs) X(_mode) X(recorder) X(next_vehicle_t) X(state) X(placed) X(command) X(mode) \
    X(last_command_t) X(failsafe_timeout_s) X(events) X(dropped) X(_ird) X(next_t) X(send)         \
    X(pop_due) X(_t_ev) X(_k) X(_rates) X(uplink) X(downlink) X(mocap_ch) X(plant)         \
    X(fast_step) X(driver) X(radio) X(mocap) X(in_flight) X(actuate) X(_periodic) X(hand)  \
    X(sampler) X(mocap_end) X(_ccapture) X(vehicle) X(_hand_at_capture) X(_drop)            \
    X(_record) X(_watch_mode) X(_plant_rest) X(_new_noise_block) X(_node_control)          \
    X(set_command) X(capture) X(tick) X(_telemetry) X(_heartbeat) X(receive) X(outbox)\
    X(deliver) X(clear) X(_cset)
#define DECLARE(n) static PyObject *n_##n;
NAMES(DECLARE)
#undef DECLARE

/* bind_loop's objects: the hand's WAITING and HOLDING, VehicleMode.OFFBOARD and the classes
   NodeDriver, VehicleSide and FmuPlant (strong references) */
static PyObject *k_waiting, *k_holding, *k_offboard, *k_node, *k_side, *k_plant;
static PyObject *step_fn; /* this module's step (the plant's fast_step where compiled) */

/* obj's instance __dict__ (a new reference) where the attribute access of each of the n
   names is the dict's (the generic getattro, and setattro with writes; no data descriptor
   of the name on the type), else NULL: then the generic access (no exception either way) */
static PyObject *plain_dict(PyObject *obj, PyObject **const names[], int n, int writes) {
    PyTypeObject *tp = Py_TYPE(obj);
    if (tp->tp_getattro != PyObject_GenericGetAttr ||
        (writes && tp->tp_setattro != PyObject_GenericSetAttr))
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *d = _PyType_Lookup(tp, *names[i]); /* borrowed; never raises */
        if (d != NULL && Py_TYPE(d)->tp_descr_set != NULL)
            return NULL;
    }
    PyObject *dict = PyObject_GenericGetDict(obj, NULL);
    if (dict == NULL || !PyDict_CheckExact(dict)) {
        PyErr_Clear();
        Py_XDECREF(dict);
        return NULL;
    }
    return dict;
}


/* *v = float(obj.name) (a float or an int); -1 with an exception */
static int aget_d(PyObject *obj, PyObject *dict, PyObject *name, double *v) {
    PyObject *o = dict_attr(obj, dict, name);
    if (o == NULL)
        return -1;
    *v = PyFloat_AsDouble(o);
    Py_DECREF(o);
    return *v == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* truth of obj.name: 0, 1, or -1 with an exception */
static int aget_b(PyObject *obj, PyObject *dict, PyObject *name) {
    PyObject *o = dict_attr(obj, dict, name);
    if (o == NULL)
        return -1;
    int b = o == Py_True ? 1 : o == Py_False || o == Py_None ? 0 : PyObject_IsTrue(o);
    Py_DECREF(o);
    return b;
}

/* obj.name is v: 0, 1, or -1 with an exception */
static int aget_is(PyObject *obj, PyObject *dict, PyObject *name, PyObject *v) {
    PyObject *o = dict_attr(obj, dict, name);
    if (o == NULL)
        return -1;
    Py_DECREF(o); /* (only its identity is compared) */
    return o == v;
}

/* f(args...) through vectorcall (the first slot free for a bound method's self) */
static PyObject *call(PyObject *f, PyObject *a, PyObject *b, PyObject *c) {
    PyObject *args[4] = {NULL, a, b, c};
    size_t n = c ? 3 : b ? 2 : a ? 1 : 0;
    return PyObject_Vectorcall(f, args + 1, n | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
}

/* obj.name(args...) without a bound method object; the result's truth is not asked */
static int call_method(PyObject *obj, PyObject *name, PyObject *a) {
    PyObject *args[2] = {obj, a};
    PyObject *r = PyObject_VectorcallMethod(name, args, a ? 2 : 1, NULL);
    Py_XDECREF(r);
    return r == NULL ? -1 : 0;
}

/* obj.name (a bound method) into *f where not there yet; -1 with an exception */
static int bind(PyObject **f, PyObject *obj, PyObject *name) {
    if (*f == NULL)
        *f = PyObject_GetAttr(obj, name);
    return *f == NULL ? -1 : 0;
}

/* one attribute read in its object slot where the type has one for it (a __slots__ entry
   or a C member, found as the generic attribute access finds it, which it is), else
   through the generic attribute access; for reads only */
typedef struct {
    PyObject *obj, *name;
    Py_ssize_t off; /* 0: the generic access */
} Slot;

static void slot_init(Slot *s, PyObject *obj, PyObject *name) {
    PyTypeObject *tp = Py_TYPE(obj);
    s->obj = obj;
    s->name = name;
    s->off = 0;
    if (tp->tp_getattro != PyObject_GenericGetAttr)
        return;
    PyObject *d = _PyType_Lookup(tp, name); /* borrowed; never raises */
    if (d == NULL || !Py_IS_TYPE(d, &PyMemberDescr_Type))
        return;
    PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
    if (m->type == T_OBJECT_EX && m->offset > 0 && PyType_IsSubtype(tp, PyDescr_TYPE(d)) &&
        m->offset + (Py_ssize_t)sizeof(PyObject *) <= tp->tp_basicsize)
        s->off = m->offset;
}

/* the attribute (a new reference); NULL with an exception */
static PyObject *slot_get(const Slot *s) {
    if (s->off) {
        PyObject *o = *(PyObject **)((char *)s->obj + s->off);
        if (o != NULL)
            return Py_NewRef(o);
    }
    return PyObject_GetAttr(s->obj, s->name); /* (an unset slot: its AttributeError) */
}

/* its truth: 0, 1, or -1 with an exception */
static int slot_b(const Slot *s) {
    PyObject *o = slot_get(s);
    if (o == NULL)
        return -1;
    int b = o == Py_True ? 1 : o == Py_False || o == Py_None ? 0 : PyObject_IsTrue(o);
    Py_DECREF(o);
    return b;
}

/* a channel's next_t as a double (a float, or an int); -1 with an exception */
static int chan_next(const Slot *s, double *v) {
    if (s->off) {
        PyObject *o = *(PyObject **)((char *)s->obj + s->off);
        if (o != NULL && PyFloat_CheckExact(o)) {
            *v = PyFloat_AS_DOUBLE(o);
            return 0;
        }
    }
    PyObject *o = slot_get(s);
    if (o == NULL)
        return -1;
    *v = PyFloat_AsDouble(o);
    Py_DECREF(o);
    return *v == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* for ta, data in pop(t): to(ta, data); -1 with an exception */
static int deliver(PyObject *pop, PyObject *to, PyObject *t) {
    PyObject *due = call(pop, t, NULL, NULL);
    if (due == NULL)
        return -1;
    PyObject *seq = PySequence_Fast(due, "pop_due must return an iterable");
    Py_DECREF(due);
    if (seq == NULL)
        return -1;
    for (Py_ssize_t i = 0; i < PySequence_Fast_GET_SIZE(seq); i++) {
        PyObject *item = PySequence_Fast_GET_ITEM(seq, i);
        if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 2) {
            PyErr_SetString(PyExc_ValueError, "pop_due must give (arrival, datagram) pairs");
            Py_DECREF(seq);
            return -1;
        }
        PyObject *r = call(to, PyTuple_GET_ITEM(item, 0), PyTuple_GET_ITEM(item, 1), NULL);
        if (r == NULL) {
            Py_DECREF(seq);
            return -1;
        }
        Py_DECREF(r);
    }
    Py_DECREF(seq);
    return 0;
}

/* *v = the float in list ev at i; -1 with an exception */
static int item_d(PyObject *ev, Py_ssize_t i, double *v) {
    if (!PyList_Check(ev) || PyList_GET_SIZE(ev) <= i) {
        PyErr_SetString(PyExc_TypeError, "advance: the side's _t_ev and _k must be lists of 4");
        return -1;
    }
    *v = PyFloat_AsDouble(PyList_GET_ITEM(ev, i));
    return *v == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* round(x) as Python's float.__round__ (half to even), an int; NULL with an exception */
static PyObject *py_round(double x) {
    double r = round(x);
    if (fabs(x - r) == 0.5)
        r = 2.0 * round(x / 2.0);
    return PyLong_FromDouble(r);
}

PyDoc_STRVAR(bind_loop_doc,
             "bind_loop(waiting, holding, offboard, node_driver, vehicle_side, fmu_plant)\n"
             "-> None\n\n"
             "The objects advance() compares with: HandState.WAITING and HOLDING,\n"
             "VehicleMode.OFFBOARD, and the classes NodeDriver, VehicleSide and FmuPlant\n"
             "(whose methods it runs inline where a driver's, side's or plant's class has\n"
             "them).");

static PyObject *bind_loop(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 6 || !PyType_Check(args[3]) || !PyType_Check(args[4]) ||
        !PyType_Check(args[5])) {
        PyErr_SetString(PyExc_TypeError, "bind_loop takes 6 arguments, the last three classes");
        return NULL;
    }
    Py_XSETREF(k_waiting, Py_NewRef(args[0]));
    Py_XSETREF(k_holding, Py_NewRef(args[1]));
    Py_XSETREF(k_offboard, Py_NewRef(args[2]));
    Py_XSETREF(k_node, Py_NewRef(args[3]));
    Py_XSETREF(k_side, Py_NewRef(args[4]));
    Py_XSETREF(k_plant, Py_NewRef(args[5]));
    Py_RETURN_NONE;
}

/* the side's attributes read or written at every event or capture: VehicleSide's
   __slots__ (read and written at their offsets; controllers/_slots.h) */
enum {
    S_FLYING, S_PLANT_T0, S_PLANT_STEPS, S_HELD, S_DROPPED_AT, S_OUTV, S_SAMPLES_LEFT,
    S_INPUTS, S_MODE, S_RECORDER, S_IRD, N_SIDE
};
static PyObject **side_names[N_SIDE] = {
    &n_flying, &n__plant_t0, &n_plant_steps, &n_held,  &n_dropped_at,
    &n__outv,  &n__samples_left, &n_inputs,  &n__mode, &n_recorder, &n__ird,
};
static Plain plain_side;
static PyObject **const vehicle_names[] = {&n_command, &n_mode, &n_last_command_t,
                                           &n_failsafe_timeout_s, &n_events, &n_outbox};
#define COUNT(a) ((int)(sizeof(a) / sizeof((a)[0])))

/* *v = out[i], out a memoryview of doubles (the plant's output array) read in place, or
   any other sequence through its item access; -1 with an exception */
static int out_item(PyObject *out, Py_ssize_t i, double *v) {
    if (PyMemoryView_Check(out) &&
        !(((PyMemoryViewObject *)out)->flags & _Py_MEMORYVIEW_RELEASED)) {
        Py_buffer *b = PyMemoryView_GET_BUFFER(out);
        if (b->ndim == 1 && b->itemsize == 8 && b->format && strcmp(b->format, "d") == 0 &&
            (b->strides == NULL || b->strides[0] == 8) && i >= 0 && i < b->shape[0]) {
            memcpy(v, (char *)b->buf + 8 * i, sizeof *v);
            return 0;
        }
    }
    PyObject *o = PySequence_GetItem(out, i);
    if (o == NULL)
        return -1;
    *v = PyFloat_AsDouble(o);
    Py_DECREF(o);
    return *v == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* the side's attribute i: as a double, its truth, is v, += by (an int); -1 with an
   exception */
static int iget_d(const Inst *in, int i, double *v) {
    PyObject *o = get(in, i);
    if (o == NULL)
        return -1;
    *v = PyFloat_AsDouble(o);
    Py_DECREF(o);
    return *v == -1.0 && PyErr_Occurred() ? -1 : 0;
}

static int iget_b(const Inst *in, int i) {
    PyObject *o = get(in, i);
    if (o == NULL)
        return -1;
    int b = o == Py_True ? 1 : o == Py_False || o == Py_None ? 0 : PyObject_IsTrue(o);
    Py_DECREF(o);
    return b;
}

static int iget_is(const Inst *in, int i, PyObject *v) {
    PyObject *o = get(in, i);
    if (o == NULL)
        return -1;
    Py_DECREF(o); /* (only its identity is compared) */
    return o == v;
}

static int iincr(const Inst *in, int i, long by) {
    PyObject *n = get(in, i), *d = NULL, *n1 = NULL;
    if (n != NULL && PyLong_CheckExact(n)) { /* (an int that fits a long: in C) */
        int over;
        long v = PyLong_AsLongAndOverflow(n, &over);
        if (!over && v > LONG_MIN + 1 && v < LONG_MAX - 1) {
            Py_DECREF(n);
            if ((n1 = PyLong_FromLong(v + by)) == NULL)
                return -1;
            int rc = put(in, i, n1);
            Py_DECREF(n1);
            return rc;
        }
        PyErr_Clear();
    }
    if (n != NULL)
        d = PyLong_FromLong(by);
    if (d != NULL)
        n1 = PyNumber_Add(n, d);
    int rc = n1 != NULL ? put(in, i, n1) : -1;
    Py_XDECREF(n);
    Py_XDECREF(d);
    Py_XDECREF(n1);
    return rc;
}

/* the loop's objects, looked up once per call (as the Python loop's locals; a bound method
   where first needed) */
typedef struct {
    PyObject *side, *peer, *after, *ev, *k, *rates, *plant, *fast, *driver, *uplink;
    PyObject *radio, *mocap, *in_flight, *actuate, *periodic, *hand, *sampler, *end;
    PyObject *cap, *vehicle, *vd, *down_pop, *mc_pop, *mc_send, *set_command, *two;
    /* (looked up where first needed) */
    PyObject *tick, *up_pop, *down_send, *receive;
    Inst si; /* the side */
    Slot up, down, mc, hand_state, hand_placed;
    int node_drop, node_actuate, node_uplink, own_periodic, own_set;
    double rate0;
} Loop;

/* if vehicle.events or vehicle.mode is not side._mode: side._watch_mode(t); -1 with an
   exception */
static int watch_node(Loop *L, PyObject *tobj) {
    PyObject *v = L->vehicle, *o = dict_attr(v, L->vd, n_events);
    if (o == NULL)
        return -1;
    int b = PyList_CheckExact(o) ? PyList_GET_SIZE(o) > 0 : PyObject_IsTrue(o);
    Py_DECREF(o);
    if (b == 0) {
        PyObject *mode = dict_attr(v, L->vd, n_mode);
        if (mode == NULL)
            return -1;
        b = iget_is(&L->si, S_MODE, mode);
        Py_DECREF(mode);
        b = b < 0 ? -1 : !b;
    }
    return b < 0 || (b && call_method(L->side, n__watch_mode, tobj) < 0) ? -1 : 0;
}

/* plant.set_command(*inputs): FmuPlant.set_command's C path inline (set_real with the
   plant's _cset) where the plant's class has that method and _cset is set, else the
   method; -1 with an exception */
static int set_command(Loop *L, PyObject *inputs) {
    if (L->own_set && PyTuple_CheckExact(inputs) && PyTuple_GET_SIZE(inputs) == 4) {
        PyObject *cs = PyObject_GetAttr(L->plant, n__cset);
        if (cs == NULL)
            return -1;
        if (PyTuple_CheckExact(cs) && PyTuple_GET_SIZE(cs) == 4) {
            PyObject *a[8];
            for (int i = 0; i < 4; i++) {
                a[i] = PyTuple_GET_ITEM(cs, i);
                a[4 + i] = PyTuple_GET_ITEM(inputs, i);
            }
            PyObject *st = set_real(NULL, a, 8);
            Py_DECREF(cs);
            long s = st ? PyLong_AsLong(st) : -1;
            Py_XDECREF(st);
            if (s == -1 && PyErr_Occurred())
                return -1;
            if (s <= 1) /* fmi2OK or fmi2Warning */
                return 0;
            /* else the method, which raises the FMU's error (after its own fmi2SetReal) */
        } else
            Py_DECREF(cs);
    }
    PyObject *args = PyTuple_CheckExact(inputs) ? Py_NewRef(inputs) : PySequence_Tuple(inputs);
    if (args == NULL)
        return -1;
    PyObject *o = bind(&L->set_command, L->plant, n_set_command) < 0
                      ? NULL
                      : PyObject_Call(L->set_command, args, NULL);
    Py_DECREF(args);
    Py_XDECREF(o);
    return o == NULL ? -1 : 0;
}

/* NodeDriver.actuate at t (command_at's fresh command, else the node's control; advance_to
   spells it out alike); -1 with an exception */
static int actuate_node(Loop *L, PyObject *tobj, double t) {
    PyObject *side = L->side;
    int b;
    PyObject *v = L->vehicle, *vd = L->vd, *inputs = dict_attr(v, vd, n_command), *cur;
    if (inputs == NULL)
        return -1;
    b = inputs == Py_None;
    if (!b && (b = aget_is(v, vd, n_mode, k_offboard)) >= 0) {
        double tc, fs;
        b = !b ? 1
            : aget_d(v, vd, n_last_command_t, &tc) < 0 ||
                    aget_d(v, vd, n_failsafe_timeout_s, &fs) < 0
                ? -1
                : !(t - tc <= fs);
    }
    if (b < 0)
        goto act_fail;
    if (b) {
        Py_DECREF(inputs);
        PyObject *a[2] = {side, tobj};
        inputs = PyObject_VectorcallMethod(n__node_control, a, 2, NULL);
        if (inputs == NULL)
            return -1;
    }
    if (watch_node(L, tobj) < 0)
        goto act_fail;
    if ((cur = get(&L->si, S_INPUTS)) == NULL)
        goto act_fail;
    b = inputs == cur ? 0 : PyObject_RichCompareBool(inputs, cur, Py_NE);
    Py_DECREF(cur);
    if (b < 0)
        goto act_fail;
    if (b) {
        if (put(&L->si, S_INPUTS, inputs) < 0 || set_command(L, inputs) < 0)
            goto act_fail;
    }
    Py_DECREF(inputs);
    return 0;
act_fail:
    Py_DECREF(inputs);
    return -1;
}

/* NodeDriver.uplink at t (its deliver of the uplink's arrivals: into the vehicle node, its
   answers onto the downlink, the mode watch, the actuator update); -1 with an exception */
static int uplink_node(Loop *L, PyObject *tobj, double t) {
    PyObject *v = L->vehicle, *o;
    if (bind(&L->up_pop, L->up.obj, n_pop_due) < 0 || bind(&L->receive, v, n_receive) < 0 ||
        deliver(L->up_pop, L->receive, tobj) < 0)
        return -1;
    PyObject *outbox = dict_attr(v, L->vd, n_outbox);
    if (outbox == NULL)
        return -1;
    int b = PyList_CheckExact(outbox) ? PyList_GET_SIZE(outbox) > 0 : PyObject_IsTrue(outbox);
    if (b > 0) { /* for frame in vehicle.outbox: side.downlink.send(t, frame) */
        PyObject *down = PyObject_GetAttr(L->side, n_downlink), *seq = NULL;
        b = down == NULL ? -1 : 0;
        if (b == 0 && L->down_send != NULL && PyMethod_Check(L->down_send) &&
            PyMethod_GET_SELF(L->down_send) != down)
            Py_CLEAR(L->down_send); /* (another downlink: its send) */
        if (b == 0 && bind(&L->down_send, down, n_send) < 0)
            b = -1;
        Py_XDECREF(down);
        if (b == 0 && (seq = PySequence_Fast(outbox, "the outbox must be a list")) == NULL)
            b = -1;
        for (Py_ssize_t i = 0; b == 0 && i < PySequence_Fast_GET_SIZE(seq); i++) {
            o = call(L->down_send, tobj, PySequence_Fast_GET_ITEM(seq, i), NULL);
            b = o == NULL ? -1 : 0;
            Py_XDECREF(o);
        }
        Py_XDECREF(seq);
        if (b == 0) { /* vehicle.outbox.clear() */
            PyObject *ob = dict_attr(v, L->vd, n_outbox);
            b = ob == NULL               ? -1
                : PyList_CheckExact(ob) ? PyList_SetSlice(ob, 0, PY_SSIZE_T_MAX, NULL)
                                        : call_method(ob, n_clear, NULL);
            Py_XDECREF(ob);
        }
    }
    Py_DECREF(outbox);
    if (b < 0)
        return -1;
    return watch_node(L, tobj) < 0 ? -1 : actuate_node(L, tobj, t);
}

/* VehicleSide._periodic at t: the peer's tick inline, telemetry and heartbeats in Python;
   -1 with an exception */
static int periodic_at(Loop *L, PyObject *tobj, double t) {
    double x;
    if (item_d(L->ev, 1, &x) < 0)
        return -1;
    if (t == x) { /* peer.tick(t); k[1] += 1; ev[1] = k[1] / rates[1] */
        PyObject *o;
        if (bind(&L->tick, L->peer, n_tick) < 0 || (o = call(L->tick, tobj, NULL, NULL)) == NULL)
            return -1;
        Py_DECREF(o);
        double rate;
        o = PyList_GET_ITEM(L->k, 1);
        long long k1 = PyLong_AsLongLong(o);
        if ((k1 == -1 && PyErr_Occurred()) || item_d(L->rates, 1, &rate) < 0)
            return -1;
        k1 += 1;
        PyObject *ko = PyLong_FromLongLong(k1);
        if (ko == NULL || PyList_SetItem(L->k, 1, ko) < 0)
            return -1;
        PyObject *eo = PyFloat_FromDouble((double)k1 / rate);
        if (eo == NULL || PyList_SetItem(L->ev, 1, eo) < 0)
            return -1;
    }
    if (item_d(L->ev, 2, &x) < 0 || (t == x && call_method(L->side, n__telemetry, tobj) < 0))
        return -1;
    if (item_d(L->ev, 3, &x) < 0)
        return -1;
    if (t == x) {
        PyObject *a[3] = {L->side, tobj, L->peer};
        PyObject *r = PyObject_VectorcallMethod(n__heartbeat, a, 3, NULL);
        if (r == NULL)
            return -1;
        Py_DECREF(r);
    }
    return 0;
}

/* the motion capture at t (VehicleSide._capture's steps, advance_to's inline spelling):
   hand, drop, sample, actuator update, record; -1 with an exception */
static int capture_at(Loop *L, PyObject *tobj, double t) {
    PyObject *side = L->side, *o;
    int b;
    if ((o = slot_get(&L->hand_state)) == NULL)
        return -1;
    Py_DECREF(o); /* (its identity compared) */
    if ((o == k_waiting || o == k_holding) && call_method(side, n__hand_at_capture, tobj) < 0)
        return -1;
    if ((b = iget_b(&L->si, S_FLYING)) < 0)
        return -1;
    if (!b) {
    } else if (!L->node_drop) {
        if (bind(&L->in_flight, L->driver, n_in_flight) < 0 ||
            (o = call(L->in_flight, side, tobj, NULL)) == NULL)
            return -1;
        Py_DECREF(o);
    } else { /* NodeDriver.in_flight: a free pendulum, not dropped yet, on the vehicle, and
                the FMU's latched flag where r_dot = s_dot = 0 (plant_dropped) */
        int held = iget_b(&L->si, S_HELD);
        if (held < 0)
            return -1;
        b = !held ? iget_is(&L->si, S_DROPPED_AT, Py_None) : 0;
        if (b > 0)
            b = slot_b(&L->hand_placed);
        if (b < 0)
            return -1;
        if (b) {
            PyObject *out = get(&L->si, S_OUTV), *iro = out ? get(&L->si, S_IRD) : NULL;
            Py_ssize_t ird = iro ? PyLong_AsSsize_t(iro) : -1;
            double rd = 1.0, sdot = 1.0;
            int rc = (ird == -1 && (iro == NULL || PyErr_Occurred())) ||
                             out_item(out, ird, &rd) < 0 ||
                             (rd == 0.0 && out_item(out, ird + 1, &sdot) < 0)
                         ? -1
                         : 0;
            Py_XDECREF(out);
            Py_XDECREF(iro);
            if (rc < 0)
                return -1;
            if (rd == 0.0 && sdot == 0.0) {
                if ((b = aget_b(L->plant, NULL, n_dropped)) < 0)
                    return -1;
                if (b && call_method(side, n__drop, tobj) < 0)
                    return -1;
            }
        }
    }
    /* the sample (a new noise block first where this one is used up) */
    PyObject *left = get(&L->si, S_SAMPLES_LEFT);
    if (left == NULL)
        return -1;
    long nleft = PyLong_AsLong(left); /* (an int) */
    Py_DECREF(left);
    if (nleft == -1 && PyErr_Occurred())
        return -1;
    b = nleft == 0;
    if (b && call_method(side, n__new_noise_block, NULL) < 0)
        return -1;
    if (iincr(&L->si, S_SAMPLES_LEFT, -1) < 0)
        return -1;
    if ((b = iget_is(&L->si, S_DROPPED_AT, Py_None)) < 0)
        return -1;
    if (b && (b = slot_b(&L->hand_placed)) < 0)
        return -1;
    PyObject *quality = PyLong_FromLong(b ? 255 : 0), *out = NULL, *data = NULL;
    if (quality == NULL || (out = get(&L->si, S_OUTV)) == NULL)
        goto fail;
    if (L->cap != Py_None) { /* (time_usec round(t * 1e6)) */
        PyObject *a[6] = {NULL, L->end, L->sampler, tobj, out, quality};
        data = PyObject_Vectorcall(L->cap, a + 1, 5 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
        if (data == NULL)
            goto fail;
    }
    if (data == NULL || data == Py_None) {
        Py_XDECREF(data);
        PyObject *us = py_round(t * 1e6);
        if (us == NULL)
            goto fail;
        PyObject *a[5] = {L->sampler, out, L->end, us, quality};
        data = PyObject_VectorcallMethod(n_capture, a, 5, NULL);
        Py_DECREF(us);
        if (data == NULL)
            goto fail;
    }
    if (bind(&L->mc_send, L->mc.obj, n_send) < 0 ||
        (o = call(L->mc_send, tobj, data, L->two)) == NULL)
        goto fail;
    Py_DECREF(o);
    Py_CLEAR(data);
    Py_CLEAR(out);
    Py_CLEAR(quality);
    /* the actuator update */
    if (!L->node_actuate) {
        if (bind(&L->actuate, L->driver, n_actuate) < 0 ||
            (o = call(L->actuate, side, tobj, NULL)) == NULL)
            return -1;
        Py_DECREF(o);
    } else if (actuate_node(L, tobj, t) < 0)
        return -1;
    if ((o = get(&L->si, S_RECORDER)) == NULL)
        return -1;
    double nv; /* (the generic access: a recorder's __dict__ is not made a dict object, which
                  would stop CPython specialising the ground's reads of it) */
    b = aget_d(o, NULL, n_next_vehicle_t, &nv);
    Py_DECREF(o);
    if (b < 0 || (t >= nv && call_method(side, n__record, tobj) < 0))
        return -1;
    return 0;
fail:
    Py_XDECREF(quality);
    Py_XDECREF(out);
    Py_XDECREF(data);
    return -1;
}

/* the plant to t (step_plant): 1 stepped or not due, 0 terminated (a drop), -1 with an
   exception */
static int plant_to(Loop *L, double t) {
    double t0;
    if (iget_d(&L->si, S_PLANT_T0, &t0) < 0)
        return -1;
    PyObject *tp = PyFloat_FromDouble(t - t0), *r;
    if (tp == NULL)
        return -1;
    if (L->fast == step_fn) /* True: stepped and read; False: not after the plant's time */
        r = step_impl(L->plant, tp);
    else if (L->fast == Py_None) /* (no C step: finish_step) */
        r = Py_NewRef(Py_None);
    else
        r = call(L->fast, L->plant, tp, NULL);
    int rc = 1;
    if (r == NULL)
        rc = -1;
    else if (r == Py_True)
        rc = iincr(&L->si, S_PLANT_STEPS, 1) < 0 ? -1 : 1;
    else if (r != Py_False) { /* what finish_step takes: the rest in Python */
        PyObject *a[3] = {L->side, r, tp};
        PyObject *ok = PyObject_VectorcallMethod(n__plant_rest, a, 3, NULL);
        rc = ok == NULL ? -1 : ok != Py_False;
        Py_XDECREF(ok);
    }
    Py_XDECREF(r);
    Py_DECREF(tp);
    return rc;
}

/* the events from the loop's start to t_until; 1 done, 0 terminated, -1 with an exception */
static int run_loop(Loop *L, double t_until, double e0, double ep) {
    PyObject *side = L->side, *o;
    for (;;) {
        /* min(e0, ep, tu, down.next_t, mc.next_t), as min compares */
        double tu, tn, t = ep < e0 ? ep : e0;
        if (chan_next(&L->up, &tu) < 0)
            return -1;
        if (tu < t)
            t = tu;
        if (chan_next(&L->down, &tn) < 0)
            return -1;
        if (tn < t)
            t = tn;
        if (chan_next(&L->mc, &tn) < 0)
            return -1;
        if (tn < t)
            t = tn;
        if (t > t_until)
            return 1;
        int b = iget_b(&L->si, S_FLYING);
        if (b < 0 || (b && (b = plant_to(L, t)) <= 0))
            return b;
        PyObject *tobj = PyFloat_FromDouble(t);
        if (tobj == NULL)
            return -1;
        if (tu <= t) {
            if (L->node_uplink) {
                if (uplink_node(L, tobj, t) < 0)
                    goto fail;
            } else if (bind(&L->uplink, L->driver, n_uplink) < 0 ||
                       (o = call(L->uplink, side, tobj, L->peer)) == NULL)
                goto fail;
            else
                Py_DECREF(o);
        }
        if (chan_next(&L->down, &tn) < 0 ||
            (tn <= t && (bind(&L->down_pop, L->down.obj, n_pop_due) < 0 ||
                         bind(&L->radio, L->peer, n_radio) < 0 ||
                         deliver(L->down_pop, L->radio, tobj) < 0)))
            goto fail;
        if (chan_next(&L->mc, &tn) < 0 ||
            (tn <= t && (bind(&L->mc_pop, L->mc.obj, n_pop_due) < 0 ||
                         bind(&L->mocap, L->peer, n_mocap) < 0 ||
                         deliver(L->mc_pop, L->mocap, tobj) < 0)))
            goto fail;
        if (t == e0) {
            if (capture_at(L, tobj, t) < 0)
                goto fail;
            o = PyList_GET_SIZE(L->k) > 0 ? PyList_GET_ITEM(L->k, 0) : NULL;
            long long k0 = o ? PyLong_AsLongLong(o) : -1;
            if (k0 == -1 && (o == NULL || PyErr_Occurred())) {
                PyErr_SetString(PyExc_TypeError, "advance: the side's _k[0] must be an int");
                goto fail;
            }
            k0 += 1;
            e0 = (double)k0 / L->rate0; /* (k0 and the rate exact doubles: Python's) */
            PyObject *ko = PyLong_FromLongLong(k0);
            if (ko == NULL || PyList_SetItem(L->k, 0, ko) < 0)
                goto fail;
            PyObject *eo = PyFloat_FromDouble(e0);
            if (eo == NULL || PyList_SetItem(L->ev, 0, eo) < 0)
                goto fail;
        }
        if (t == ep) { /* t is at most each of the three: equal to one of them */
            double x;
            if (L->own_periodic) {
                if (periodic_at(L, tobj, t) < 0)
                    goto fail;
            } else if (bind(&L->periodic, side, n__periodic) < 0 ||
                       (o = call(L->periodic, tobj, L->peer, NULL)) == NULL)
                goto fail;
            else
                Py_DECREF(o);
            if (item_d(L->ev, 1, &ep) < 0 || item_d(L->ev, 2, &x) < 0)
                goto fail;
            if (x < ep)
                ep = x;
            if (item_d(L->ev, 3, &x) < 0)
                goto fail;
            if (x < ep)
                ep = x;
        }
        if (L->after != Py_None) {
            if ((o = call(L->after, tobj, NULL, NULL)) == NULL)
                goto fail;
            Py_DECREF(o);
        }
        Py_DECREF(tobj);
        continue;
    fail:
        Py_DECREF(tobj);
        return -1;
    }
}

PyDoc_STRVAR(advance_doc,
             "advance(side, t_until, peer, after) -> bool or None\n\n"
             "VehicleSide.advance_to(t_until, peer, after)'s inline loop (its Python twin,\n"
             "harness/core/vehicle_side.py): the same events in the same order with the same\n"
             "floats, the plant stepped by step() here and everything else called back in\n"
             "Python. None with nothing run where it does not take the side (bind_loop not\n"
             "called, or the side's attributes are not plain): the Python loop runs then.");

static PyObject *advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "advance takes 4 arguments, got %zd", nargs);
        return NULL;
    }
    double t_until = PyFloat_AsDouble(args[1]);
    if (t_until == -1.0 && PyErr_Occurred())
        return NULL;
    if (k_waiting == NULL)
        Py_RETURN_NONE;
    Loop L = {.side = args[0], .peer = args[2], .after = args[3]};
    PyObject *side = L.side;
    reach(side, &plain_side, side_names, N_SIDE, &L.si);
    if (L.si.off == NULL || L.si.dict != NULL) { /* (not VehicleSide's slots: Python) */
        Py_XDECREF(L.si.dict);
        Py_RETURN_NONE;
    }
    PyObject *res = NULL, *up = NULL, *down = NULL, *mc = NULL;
    double e0, ep, x;
#define GET(var, obj, dict, name)                                                          \
    if ((var = dict_attr(obj, dict, n_##name)) == NULL)                                         \
        goto done;
    GET(L.ev, side, NULL, _t_ev)
    GET(L.k, side, NULL, _k)
    GET(L.rates, side, NULL, _rates)
    if (!PyList_Check(L.k) || PyList_GET_SIZE(L.k) < 4 || item_d(L.rates, 0, &L.rate0) < 0 ||
        item_d(L.ev, 0, &e0) < 0 || item_d(L.ev, 1, &ep) < 0 || item_d(L.ev, 2, &x) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "advance: the side's _k must be a list of 4");
        goto done;
    }
    if (x < ep) /* min(ev[1], ev[2], ev[3]), as min compares */
        ep = x;
    if (item_d(L.ev, 3, &x) < 0)
        goto done;
    if (x < ep)
        ep = x;
    GET(up, side, NULL, uplink)
    GET(down, side, NULL, downlink)
    GET(mc, side, NULL, mocap_ch)
    GET(L.plant, side, NULL, plant)
    GET(L.fast, L.plant, NULL, fast_step)
    GET(L.driver, side, NULL, driver)
    GET(L.hand, side, NULL, hand)
    GET(L.sampler, side, NULL, sampler)
    GET(L.end, side, NULL, mocap_end)
    GET(L.cap, side, NULL, _ccapture)
    GET(L.vehicle, side, NULL, vehicle)
#undef GET
    if ((L.two = PyLong_FromLong(2)) == NULL)
        goto done;
    /* NodeDriver's own in_flight and actuate run inline, a driver's overrides as methods */
    /* (as type(driver).in_flight is NodeDriver.in_flight: both plain functions) */
    PyTypeObject *drive = Py_TYPE(L.driver), *node = (PyTypeObject *)k_node;
    L.node_drop = _PyType_Lookup(drive, n_in_flight) == _PyType_Lookup(node, n_in_flight);
    L.node_actuate = _PyType_Lookup(drive, n_actuate) == _PyType_Lookup(node, n_actuate);
    L.node_uplink = L.node_actuate &&
                    _PyType_Lookup(drive, n_uplink) == _PyType_Lookup(node, n_uplink) &&
                    _PyType_Lookup(drive, n_deliver) == _PyType_Lookup(node, n_deliver);
    L.own_set = _PyType_Lookup(Py_TYPE(L.plant), n_set_command) ==
                _PyType_Lookup((PyTypeObject *)k_plant, n_set_command);
    L.own_periodic = _PyType_Lookup(Py_TYPE(side), n__periodic) ==
                     _PyType_Lookup((PyTypeObject *)k_side, n__periodic);
    if (L.node_actuate)
        L.vd = plain_dict(L.vehicle, vehicle_names, COUNT(vehicle_names), 0);
    slot_init(&L.up, up, n_next_t);
    slot_init(&L.down, down, n_next_t);
    slot_init(&L.mc, mc, n_next_t);
    slot_init(&L.hand_state, L.hand, n_state);
    slot_init(&L.hand_placed, L.hand, n_placed);
    int rc = run_loop(&L, t_until, e0, ep);
    if (rc >= 0)
        res = Py_NewRef(rc ? Py_True : Py_False);
done:
    Py_XDECREF(up);
    Py_XDECREF(down);
    Py_XDECREF(mc);
    PyObject **own[] = {&L.ev,      &L.k,        &L.rates,   &L.plant,   &L.fast,
                        &L.driver,  &L.uplink,   &L.radio,   &L.mocap,   &L.in_flight,
                        &L.actuate, &L.periodic, &L.hand,    &L.sampler, &L.end,
                        &L.cap,     &L.vehicle,  &L.vd,      &L.down_pop, &L.mc_pop,
                        &L.mc_send, &L.set_command, &L.two, &L.tick,
                        &L.up_pop, &L.down_send, &L.receive};
    for (size_t i = 0; i < sizeof own / sizeof own[0]; i++)
        Py_CLEAR(*own[i]);
    return res;
}

static PyMethodDef methods[] = {
    {"set_real", (PyCFunction)(void (*)(void))set_real, METH_FASTCALL, set_real_doc},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, step_doc},
    {"step_read", (PyCFunction)(void (*)(void))step_read, METH_FASTCALL, step_read_doc},
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL, advance_doc},
    {"bind_loop", (PyCFunction)(void (*)(void))bind_loop, METH_FASTCALL, bind_loop_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cplant",
    "The plant's step and the vehicle side's event loop in C (see harness/core/plant.py and\n"
    "vehicle_side.py).",
    -1,
    methods,
};

PyMODINIT_FUNC PyInit__cplant(void) {
    if ((s_cstep = PyUnicode_InternFromString("_cstep")) == NULL ||
        (s_terminated = PyUnicode_InternFromString("_terminated")) == NULL ||
        (s_time = PyUnicode_InternFromString("_time")) == NULL)
        return NULL;
#define INTERN(n)                                                                          \
    if ((n_##n = PyUnicode_InternFromString(#n)) == NULL)                                  \
        return NULL;
    NAMES(INTERN)
#undef INTERN
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && (step_fn = PyObject_GetAttrString(m, "step")) == NULL)
        Py_CLEAR(m);
    return m;
}
