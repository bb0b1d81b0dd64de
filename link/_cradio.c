/*
 * flypend.link._cradio: a plain FIFO radio channel in C (an optional speed-up).
 *
 * Fifo is the state and the hot path of flypend.link.radio.VirtualChannel for a plain
 * model (RadioModel.plain: latency, FIFO order, Bernoulli loss) that does not reorder:
 * send() is VirtualChannel.send's plain path (and RadioModel.transmit's steps for a
 * frame named with kind=), pop_due() VirtualChannel.pop_due on the FIFO queue,
 * statement for statement, IEEE doubles (built with -ffp-contract=off). The queue,
 * next_t, the last arrival, the loss run and the channel's counters live here, and each
 * counter that changes is written through into its slot of the channel's ChannelStats
 * (a slots dataclass: the slot found once from the class's member descriptor, no
 * attribute look-up), which so reads as the Python path's at any time, held or not.
 * The loss draws come from the channel's _Uniforms (link/radio.py): its buffered list is
 * read in place, and the object itself is called for each new block (it refills the
 * list), so the draws and their order are the Python path's.
 *
 * radio._FifoChannel (a VirtualChannel) subclasses Fifo; tests/link/test_link_radio_c.py
 * compares it with the Python path on random sends.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>
#include <structmember.h>

/* the ChannelStats counters the channel keeps (their slots in Fifo.off) */
enum Field { F_SENT, F_DATAGRAMS, F_BYTES, F_DELIVERED, F_LOST, F_RANDOM, F_BURSTS, F_SUM, F_MAX, NF };

static const char *const FIELDS[NF] = {"sent",        "datagrams",    "bytes_sent",
                                       "delivered",   "lost",         "lost_random",
                                       "loss_bursts", "latency_sum_s", "latency_max_s"};
static PyObject *s_field[NF], *s_kind, *s_buf, *s_i;

typedef struct {
    double arr;     /* arrival [s] */
    double ts;      /* send time [s] */
    PyObject *data; /* the datagram (owned) */
    PyObject *ks;   /* its KindStats (owned), NULL for a frame sent without kind */
    long long frames;
} Entry;

typedef struct {
    PyObject_HEAD
    Entry *q; /* ring buffer of cap entries, len of them from head */
    Py_ssize_t cap, head, len;
    double next_t, lat, loss, last_arrival;
    int prev_lost;
    PyObject *stats; /* ChannelStats */
    Py_ssize_t off[NF]; /* its counters' slot offsets */
    PyObject *u;     /* the loss stream (_Uniforms) */
    PyObject *ubuf;  /* its current block (a list of floats) */
    Py_ssize_t ui;   /* the next draw's index in it */
    long long sent, datagrams, bytes_sent, lost, lost_random, loss_bursts, delivered;
    double latency_sum_s, latency_max_s;
    PyObject *next_obj; /* next_t as a float object (the attribute next_t: an object slot,
                           which CPython reads at an attribute load without a call) */
} Fifo;

/* s->next_t = v, and its float object; -1 with an exception */
static int set_next(Fifo *s, double v) {
    if (s->next_obj && memcmp(&v, &s->next_t, sizeof v) == 0)
        return 0; /* the same bits: the same float */
    PyObject *f = PyFloat_FromDouble(v);
    if (!f) return -1;
    Py_XSETREF(s->next_obj, f);
    s->next_t = v;
    return 0;
}

/* --- the ChannelStats slots ---------------------------------------------------------- */

/* The slot offsets of st's counters, from its class's member descriptors. */
static int find_slots(PyObject *st, Py_ssize_t *off) {
    for (int k = 0; k < NF; k++) {
        PyObject *d = PyObject_GetAttr((PyObject *)Py_TYPE(st), s_field[k]);
        if (!d) return -1;
        int ok = Py_IS_TYPE(d, &PyMemberDescr_Type);
        if (ok) {
            PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
            ok = m->type == T_OBJECT_EX && !(m->flags & READONLY) &&
                 PyObject_TypeCheck(st, PyDescr_TYPE(d));
            off[k] = m->offset;
        }
        Py_DECREF(d);
        if (!ok) {
            PyErr_Format(PyExc_TypeError, "_cradio.Fifo: the stats' %s must be a slot",
                         FIELDS[k]);
            return -1;
        }
    }
    return 0;
}

/* Write the new value v (a new reference, NULL on error) into counter k's slot. */
static int put(Fifo *s, int k, PyObject *v) {
    if (!v) return -1;
    PyObject **slot = (PyObject **)((char *)s->stats + s->off[k]);
    Py_XSETREF(*slot, v);
    return 0;
}

static int put_ll(Fifo *s, int k, long long v) { return put(s, k, PyLong_FromLongLong(v)); }

static int put_d(Fifo *s, int k, double v) { return put(s, k, PyFloat_FromDouble(v)); }

/* --- the queue ------------------------------------------------------------------------ */

static void clear_queue(Fifo *s) {
    while (s->len) {
        Entry *e = &s->q[s->head];
        s->head = (s->head + 1) % s->cap;
        s->len--;
        Py_XDECREF(e->ks);
        Py_DECREF(e->data);
    }
    s->head = 0;
}

static int grow(Fifo *s) {
    Py_ssize_t cap = s->cap ? 2 * s->cap : 64;
    Entry *q = PyMem_New(Entry, cap);
    if (!q) {
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < s->len; i++) q[i] = s->q[(s->head + i) % s->cap];
    PyMem_Free(s->q);
    s->q = q;
    s->cap = cap;
    s->head = 0;
    return 0;
}

/* --- the loss stream -------------------------------------------------------------------- */

static int load_block(Fifo *s) {
    PyObject *buf = PyObject_GetAttr(s->u, s_buf);
    if (!buf) return -1;
    if (!PyList_Check(buf)) {
        Py_DECREF(buf);
        PyErr_SetString(PyExc_TypeError, "_cradio.Fifo: the loss stream's _buf must be a list");
        return -1;
    }
    PyObject *i = PyObject_GetAttr(s->u, s_i);
    if (!i) {
        Py_DECREF(buf);
        return -1;
    }
    Py_ssize_t ui = PyNumber_AsSsize_t(i, PyExc_OverflowError);
    Py_DECREF(i);
    if (ui == -1 && PyErr_Occurred()) {
        Py_DECREF(buf);
        return -1;
    }
    Py_XSETREF(s->ubuf, buf);
    s->ui = ui;
    return 0;
}

/* The next U[0, 1) draw, what calling the _Uniforms gives. */
static int draw(Fifo *s, double *out) {
    if (s->ui >= 0 && s->ui < PyList_GET_SIZE(s->ubuf)) {
        PyObject *x = PyList_GET_ITEM(s->ubuf, s->ui);
        double v = PyFloat_CheckExact(x) ? PyFloat_AS_DOUBLE(x) : PyFloat_AsDouble(x);
        if (v == -1.0 && PyErr_Occurred()) return -1;
        s->ui++;
        *out = v;
        return 0;
    }
    /* the block is used up: the stream, told where it stands, draws (and refills) */
    PyObject *i = PyLong_FromSsize_t(s->ui);
    if (!i) return -1;
    int rc = PyObject_SetAttr(s->u, s_i, i);
    Py_DECREF(i);
    if (rc < 0) return -1;
    PyObject *x = PyObject_CallNoArgs(s->u);
    if (!x) return -1;
    double v = PyFloat_AsDouble(x);
    Py_DECREF(x);
    if (v == -1.0 && PyErr_Occurred()) return -1;
    if (load_block(s) < 0) return -1;
    *out = v;
    return 0;
}

/* --- KindStats counters (frames sent with kind=, a slow path) ---------------------------- */

static int add_attr(PyObject *o, const char *name, PyObject *delta) {
    PyObject *v = PyObject_GetAttrString(o, name);
    if (!v) return -1;
    PyObject *w = PyNumber_InPlaceAdd(v, delta);
    Py_DECREF(v);
    if (!w) return -1;
    int rc = PyObject_SetAttrString(o, name, w);
    Py_DECREF(w);
    return rc;
}

static int add_int(PyObject *o, const char *name, long long d) {
    PyObject *delta = PyLong_FromLongLong(d);
    if (!delta) return -1;
    int rc = add_attr(o, name, delta);
    Py_DECREF(delta);
    return rc;
}

/* KindStats.delivered_copy's kind part: one copy after lat [s]. */
static int kind_delivered(PyObject *ks, double lat) {
    if (add_int(ks, "delivered", 1) < 0) return -1;
    PyObject *d = PyFloat_FromDouble(lat);
    if (!d) return -1;
    int rc = add_attr(ks, "latency_sum_s", d);
    if (rc == 0) {
        PyObject *mx = PyObject_GetAttrString(ks, "latency_max_s");
        rc = -1;
        if (mx) {
            int gt = PyObject_RichCompareBool(d, mx, Py_GT);
            Py_DECREF(mx);
            rc = gt < 0 ? -1 : gt ? PyObject_SetAttrString(ks, "latency_max_s", d) : 0;
        }
    }
    Py_DECREF(d);
    return rc;
}

/* --- the type ------------------------------------------------------------------------- */

static PyObject *fifo_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    Fifo *s = (Fifo *)type->tp_alloc(type, 0);
    if (!s) return NULL;
    if (set_next(s, INFINITY) < 0) {
        Py_DECREF(s);
        return NULL;
    }
    s->last_arrival = -INFINITY;
    return (PyObject *)s;
}

static int fifo_traverse(Fifo *s, visitproc visit, void *arg) {
    Py_VISIT(s->stats);
    Py_VISIT(s->u);
    Py_VISIT(s->ubuf);
    for (Py_ssize_t i = 0; i < s->len; i++) {
        Entry *e = &s->q[(s->head + i) % s->cap];
        Py_VISIT(e->data);
        Py_VISIT(e->ks);
    }
    return 0;
}

static int fifo_clear(Fifo *s) {
    clear_queue(s);
    Py_CLEAR(s->stats);
    Py_CLEAR(s->u);
    Py_CLEAR(s->ubuf);
    return 0;
}

static void fifo_dealloc(Fifo *s) {
    PyObject_GC_UnTrack(s);
    fifo_clear(s);
    Py_CLEAR(s->next_obj);
    PyMem_Free(s->q);
    s->q = NULL;
    Py_TYPE(s)->tp_free((PyObject *)s);
}

static PyObject *fifo_setup(Fifo *s, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError,
                        "_setup(latency_s, loss_rate, stats, uniforms) takes 4 arguments");
        return NULL;
    }
    double lat = PyFloat_AsDouble(args[0]);
    if (lat == -1.0 && PyErr_Occurred()) return NULL;
    double loss = PyFloat_AsDouble(args[1]);
    if (loss == -1.0 && PyErr_Occurred()) return NULL;
    Py_ssize_t off[NF];
    if (find_slots(args[2], off) < 0) return NULL;
    PyObject *old = s->u;
    s->u = Py_NewRef(args[3]);
    if (load_block(s) < 0) {
        Py_SETREF(s->u, old);
        return NULL;
    }
    Py_XDECREF(old);
    Py_XSETREF(s->stats, Py_NewRef(args[2]));
    memcpy(s->off, off, sizeof off);
    clear_queue(s);
    s->lat = lat;
    s->loss = loss;
    if (set_next(s, INFINITY) < 0) return NULL;
    s->last_arrival = -INFINITY;
    s->prev_lost = 0;
    s->sent = s->datagrams = s->bytes_sent = s->lost = s->lost_random = s->loss_bursts = 0;
    s->delivered = 0;
    s->latency_sum_s = s->latency_max_s = 0.0;
    Py_RETURN_NONE;
}

static const char *const SEND_ARGS[] = {"t", "data", "frames", "kind"};

static PyObject *fifo_send(Fifo *s, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    PyObject *a[4] = {NULL, NULL, NULL, NULL};
    if (!s->stats) {
        PyErr_SetString(PyExc_RuntimeError, "_cradio.Fifo: _setup() was not called");
        return NULL;
    }
    if (nargs > 4) {
        PyErr_Format(PyExc_TypeError, "send() takes at most 4 arguments (%zd given)", nargs);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < nargs; i++) a[i] = args[i];
    Py_ssize_t nkw = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
    for (Py_ssize_t k = 0; k < nkw; k++) {
        PyObject *key = PyTuple_GET_ITEM(kwnames, k);
        int j = 0;
        while (j < 4 && PyUnicode_CompareWithASCIIString(key, SEND_ARGS[j]) != 0) j++;
        if (j == 4) {
            PyErr_Format(PyExc_TypeError, "send() got an unexpected keyword argument '%U'", key);
            return NULL;
        }
        if (a[j]) {
            PyErr_Format(PyExc_TypeError, "send() got multiple values for argument '%s'",
                         SEND_ARGS[j]);
            return NULL;
        }
        a[j] = args[nargs + k];
    }
    if (!a[0] || !a[1]) {
        PyErr_SetString(PyExc_TypeError, "send() missing required argument 't' or 'data'");
        return NULL;
    }
    double t = PyFloat_AsDouble(a[0]);
    if (t == -1.0 && PyErr_Occurred()) return NULL;
    Py_ssize_t n = PyObject_Size(a[1]);
    if (n < 0) return NULL;
    long long frames = 1;
    if (a[2]) {
        frames = PyLong_AsLongLong(a[2]);
        if (frames == -1 && PyErr_Occurred()) return NULL;
    }
    PyObject *ks = NULL; /* RadioModel.transmit's per-kind counters */
    if (a[3] && a[3] != Py_None) {
        ks = PyObject_CallMethodOneArg(s->stats, s_kind, a[3]);
        if (!ks) return NULL;
        if (add_int(ks, "sent", 1) < 0 || add_int(ks, "bytes_sent", n) < 0) goto fail;
    }
    s->sent += frames;
    s->datagrams += 1;
    s->bytes_sent += n;
    if (put_ll(s, F_SENT, s->sent) < 0 || put_ll(s, F_DATAGRAMS, s->datagrams) < 0 ||
        put_ll(s, F_BYTES, s->bytes_sent) < 0)
        goto fail;
    if (s->loss > 0.0) {
        double u;
        if (draw(s, &u) < 0) goto fail;
        if (u < s->loss) {
            s->lost += frames;
            s->lost_random += frames;
            if (put_ll(s, F_LOST, s->lost) < 0 || put_ll(s, F_RANDOM, s->lost_random) < 0)
                goto fail;
            if (ks && add_int(ks, "lost", 1) < 0) goto fail;
            if (!s->prev_lost) {
                s->loss_bursts += 1;
                if (put_ll(s, F_BURSTS, s->loss_bursts) < 0) goto fail;
            }
            s->prev_lost = 1;
            Py_XDECREF(ks);
            Py_RETURN_NONE;
        }
    }
    s->prev_lost = 0;
    double arr = t + s->lat;
    if (arr < s->last_arrival) arr = s->last_arrival;
    s->last_arrival = arr;
    if (s->len == s->cap && grow(s) < 0) goto fail;
    if (arr < s->next_t && set_next(s, arr) < 0) goto fail; /* (before it is queued) */
    Entry *e = &s->q[(s->head + s->len) % s->cap];
    e->arr = arr;
    e->ts = t;
    e->data = Py_NewRef(a[1]);
    e->ks = ks; /* the reference taken above */
    e->frames = frames;
    s->len++;
    Py_RETURN_NONE;
fail:
    Py_XDECREF(ks);
    return NULL;
}

static PyObject *fifo_pop_due(Fifo *s, PyObject *arg) {
    double t = PyFloat_AsDouble(arg);
    if (t == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *out = PyList_New(0);
    if (!out) return NULL;
    if (!s->len || s->q[s->head].arr > t) return out;
    while (s->len && s->q[s->head].arr <= t) {
        Entry e = s->q[s->head];
        PyObject *arr = PyFloat_FromDouble(e.arr);
        PyObject *pair = arr ? PyTuple_Pack(2, arr, e.data) : NULL;
        Py_XDECREF(arr);
        if (!pair || PyList_Append(out, pair) < 0) {
            Py_XDECREF(pair);
            Py_DECREF(out);
            return NULL;
        }
        Py_DECREF(pair);
        s->head = (s->head + 1) % s->cap;
        s->len--;
        double lat = e.arr - e.ts;
        s->delivered += e.frames;
        s->latency_sum_s += lat * (double)e.frames;
        int rc = put_ll(s, F_DELIVERED, s->delivered);
        if (rc == 0) rc = put_d(s, F_SUM, s->latency_sum_s);
        if (rc == 0 && lat > s->latency_max_s) {
            s->latency_max_s = lat;
            rc = put_d(s, F_MAX, lat);
        }
        if (rc == 0 && e.ks) rc = kind_delivered(e.ks, lat);
        Py_XDECREF(e.ks);
        Py_DECREF(e.data);
        if (rc < 0) {
            Py_DECREF(out);
            return NULL;
        }
    }
    if (set_next(s, s->len ? s->q[s->head].arr : INFINITY) < 0) {
        Py_DECREF(out);
        return NULL;
    }
    return out;
}

static PyObject *fifo_next_arrival(Fifo *s, PyObject *Py_UNUSED(ignored)) {
    return PyFloat_FromDouble(s->next_t);
}

static PyObject *fifo_in_flight(Fifo *s, PyObject *Py_UNUSED(ignored)) {
    long long n = 0;
    for (Py_ssize_t i = 0; i < s->len; i++) n += s->q[(s->head + i) % s->cap].frames;
    return PyLong_FromLongLong(n);
}

static PyObject *fifo_stats(Fifo *s, void *Py_UNUSED(closure)) {
    if (!s->stats) {
        PyErr_SetString(PyExc_RuntimeError, "_cradio.Fifo: _setup() was not called");
        return NULL;
    }
    return Py_NewRef(s->stats);
}

static PyMethodDef fifo_methods[] = {
    {"_setup", (PyCFunction)(void (*)(void))fifo_setup, METH_FASTCALL,
     "_setup(latency_s, loss_rate, stats, uniforms): empty the queue, zero the counters, "
     "take this ChannelStats and loss stream."},
    {"send", (PyCFunction)(void (*)(void))fifo_send, METH_FASTCALL | METH_KEYWORDS,
     "send(t, data, frames=1, kind=None): offer a datagram at time t [s]."},
    {"pop_due", (PyCFunction)fifo_pop_due, METH_O,
     "pop_due(t): every (arrival, datagram) with arrival <= t, in arrival order."},
    {"next_arrival", (PyCFunction)fifo_next_arrival, METH_NOARGS,
     "Time [s] of the earliest pending arrival, inf if none."},
    {"in_flight", (PyCFunction)fifo_in_flight, METH_NOARGS,
     "Number of frames sent but not yet popped."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef fifo_members[] = {
    {"next_t", T_OBJECT_EX, offsetof(Fifo, next_obj), READONLY,
     "Time [s] of the earliest pending arrival, inf if none."},
    {NULL, 0, 0, 0, NULL},
};

static PyGetSetDef fifo_getset[] = {
    {"stats", (getter)fifo_stats, NULL,
     "The channel's ChannelStats (its counters written through at each change).", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject FifoType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "flypend.link._cradio.Fifo",
    .tp_basicsize = sizeof(Fifo),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "A plain FIFO radio channel's queue, counters and hot path "
              "(flypend.link.radio.VirtualChannel).",
    .tp_new = fifo_new,
    .tp_dealloc = (destructor)fifo_dealloc,
    .tp_traverse = (traverseproc)fifo_traverse,
    .tp_clear = (inquiry)fifo_clear,
    .tp_methods = fifo_methods,
    .tp_members = fifo_members,
    .tp_getset = fifo_getset,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cradio",
    "A plain FIFO radio channel in C (flypend.link.radio.VirtualChannel's fast path).", -1,
    NULL,
};

PyMODINIT_FUNC PyInit__cradio(void) {
    struct {
        PyObject **p;
        const char *s;
    } names[] = {
        {&s_kind, "kind"},
        {&s_buf, "_buf"},
        {&s_i, "_i"},
    };
    for (size_t k = 0; k < sizeof names / sizeof names[0]; k++)
        if (!(*names[k].p = PyUnicode_InternFromString(names[k].s))) return NULL;
    for (int k = 0; k < NF; k++)
        if (!(s_field[k] = PyUnicode_InternFromString(FIELDS[k]))) return NULL;
    if (PyType_Ready(&FifoType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    if (PyModule_AddObjectRef(m, "Fifo", (PyObject *)&FifoType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
