/*
 * flypend.link._cwire: the fast wire path in C (an optional speed-up).
 *
 * feed() is LinkEnd.feed's datagram path (link/codec.py) for whole MAVLink 2 frames:
 * the frame split, then per frame the checks of LinkEnd._feed_frame in their order
 * (flags, CRC, signature, peer system, state component, unsigned command) and the hot_*
 * validators of link/validate.py (values, NED/FRD -> O/FLU), statement for statement,
 * IEEE doubles (built with -ffp-contract=off). What is not the five high-rate
 * messages goes back to LinkEnd._feed_pymavlink, the signature to
 * LinkEnd._signature and every refusal to LinkEnd._reject: one implementation of
 * each, in Python. The counters are the end's LinkStats, updated as the Python does.
 *
 * feed_capture() is feed() that hands one motion capture (a pose and its marker) back
 * as plain values (LinkEnd.feed_capture).
 *
 * frame(), pack_mocap(), pack_marker() and pack_command() are link/_wire.pack_frame and
 * LinkEnd.pack_mocap / pack_marker / pack_command for an end that does not sign: the
 * same bytes.
 *
 * servo_ok() is link/ardupilot_json.ServoCheck's test of a valid packet and servo_motors()
 * ServoReceiver.motors for ArduPilot's servo packets
 * (frame_count rules, counters, PWM to motor units).
 *
 * Anything outside what they handle exactly (not whole frames, an argument that is not
 * an exact float or int, a value out of a field's range, a signing end when packing)
 * returns None, and the caller runs the Python path, which gives the same result or
 * raises what it raises. tests/link/test_link_cwire.py compares both paths on random,
 * damaged, signed and malformed input.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <structmember.h>

#include "_attr.h"

enum { K_SAT, K_MOCAP, K_MARK, K_ATT, K_LPOS, NK };

static const char *const FORMATS[NK] = {"<I4fffffBBB", "<Q4ffff21f", "<QfffB", "<Iffffff",
                                        "<Iffffff"};
static const Py_ssize_t SIZES[NK] = {39, 120, 21, 28, 28};

typedef struct {
    uint32_t id;
    uint8_t extra;
    double stamp_unit;
    PyObject *cls; /* the decoded message's named tuple class */
} Kind;

static Kind kinds[NK];
static int configured = 0;
static double quat_tol;      /* |q|^2 - 1 bound of a pose's quaternion */
static long type_mask_ok;    /* SET_ATTITUDE_TARGET type_mask accepted */
static unsigned command_mask; /* kinds that are commands (unsigned_command) */
static double S_HALF;        /* sqrt(0.5), as frames._S */

static PyObject *s_stats, *s_hot_mask, *s_peer_system, *s_state_component, *s_state_ids,
    *s_signs, *s_full, *s_system_id, *s_component_id, *s_reject, *s_signature, *s_unheard,
    *s_ignore, *s_feed_pymavlink, *s_seq, *s_src_system, *s_src_component, *s_signing, *s_sign_outgoing;
static PyObject *s_cfeed, *s_datagram, *s_buf, *s_buf_index, *s_mav_c;
static PyObject *r_unexpected, *r_foreign_system, *r_foreign_component, *r_unsigned_command,
    *r_not_for_us, *r_bad_type_mask, *r_bad_value;

/* --- CRC-16/MCRF4XX, MAVLink's crc_accumulate, from tables, 8 bytes at a time --------- */

/* crc_table[0][b]: crc_accumulate of byte b on a zero register (the byte-wise table);
   crc_table[k][b]: that of byte b followed by k zero bytes (slicing by 8: the register
   is linear in its bytes, so the CRC of 8 bytes is the XOR of the 8 bytes' terms) */
static uint16_t crc_table[8][256];

static void crc_init(void) {
    for (int b = 0; b < 256; b++) { /* crc_accumulate of byte b on a zero low byte */
        uint8_t tmp = (uint8_t)b;
        tmp ^= (uint8_t)(tmp << 4);
        crc_table[0][b] = (uint16_t)(((uint16_t)tmp << 8) ^ ((uint16_t)tmp << 3) ^ (tmp >> 4));
    }
    for (int k = 1; k < 8; k++)
        for (int b = 0; b < 256; b++) {
            uint16_t c = crc_table[k - 1][b];
            crc_table[k][b] = (uint16_t)((c >> 8) ^ crc_table[0][c & 0xFF]);
        }
}

static uint16_t crc_acc(const uint8_t *p, Py_ssize_t n, uint16_t crc) {
    while (n >= 8) {
        unsigned lo = (p[0] ^ crc) & 0xFF, hi = (p[1] ^ (crc >> 8)) & 0xFF;
        crc = (uint16_t)(crc_table[7][lo] ^ crc_table[6][hi] ^ crc_table[5][p[2]] ^
                         crc_table[4][p[3]] ^ crc_table[3][p[4]] ^ crc_table[2][p[5]] ^
                         crc_table[1][p[6]] ^ crc_table[0][p[7]]);
        p += 8;
        n -= 8;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        crc = (uint16_t)((crc >> 8) ^ crc_table[0][(uint8_t)(p[i] ^ (crc & 0xFF))]);
    return crc;
}

/* --- little-endian fields -------------------------------------------------------------- */

static uint32_t u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

static uint64_t u64(const uint8_t *p) { return (uint64_t)u32(p) | ((uint64_t)u32(p + 4) << 32); }

/* a float32 field as a double, as struct's '<f' (PyFloat_Unpack4: the C cast) */
static double f32(const uint8_t *p) {
    uint32_t bits = u32(p);
    float f;
    memcpy(&f, &bits, 4);
    return (double)f;
}

static void put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void put_u64(uint8_t *p, uint64_t v) {
    put_u32(p, (uint32_t)v);
    put_u32(p + 4, (uint32_t)(v >> 32));
}

/* a double packed as struct's '<f' (PyFloat_Pack4); -1 where struct raises (overflow) */
static int put_f32(uint8_t *p, double x) {
    float y = (float)x;
    if (isinf(y) && !isinf(x))
        return -1;
    uint32_t bits;
    memcpy(&bits, &y, 4);
    put_u32(p, bits);
    return 0;
}

/* --- counters (the end's LinkStats, as the Python updates them) ------------------------ */

/* LinkStats is a slots dataclass: its fields are member descriptors, read and written
   here through their PyMemberDef as the descriptors themselves do (any other stats
   object through getattr/setattr) */
enum { F_CORRUPTED, F_DELIVERED, F_AGE_SUM, F_AGE_COUNT, F_AGE_MAX, F_SENT, NF };
static PyTypeObject *stats_type;
static PyMemberDef *fields[NF];
static PyObject *field_names[NF];

static PyObject *get_field(PyObject *st, int f) {
    if (Py_TYPE(st) == stats_type)
        return PyMember_GetOne((const char *)st, fields[f]);
    return PyObject_GetAttr(st, field_names[f]);
}

static int set_field(PyObject *st, int f, PyObject *v) {
    if (Py_TYPE(st) == stats_type)
        return PyMember_SetOne((char *)st, fields[f], v);
    return PyObject_SetAttr(st, field_names[f], v);
}

static int add_one(PyObject *st, int f) {
    PyObject *v = get_field(st, f);
    if (v == NULL)
        return -1;
    PyObject *nv;
    long x;
    if (PyLong_CheckExact(v) && (x = PyLong_AsLong(v)) != -1 && x < LONG_MAX)
        nv = PyLong_FromLong(x + 1);
    else {
        PyErr_Clear();
        PyObject *one = PyLong_FromLong(1);
        nv = one ? PyNumber_Add(v, one) : NULL;
        Py_XDECREF(one);
    }
    Py_DECREF(v);
    if (nv == NULL)
        return -1;
    int r = set_field(st, f, nv);
    Py_DECREF(nv);
    return r;
}

static double get_double(PyObject *st, int f) {
    PyObject *v = get_field(st, f);
    if (v == NULL)
        return -1.0;
    double r = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return r;
}

static int set_double(PyObject *st, int f, double x) {
    PyObject *v = PyFloat_FromDouble(x);
    if (v == NULL)
        return -1;
    int r = set_field(st, f, v);
    Py_DECREF(v);
    return r;
}

/* --- attributes of the end and its pymavlink instance ---------------------------------- */

/* Classes whose instances keep these attributes in their __dict__, with no data
   descriptor of the same name on the class (checked by configure): read straight from
   the dict, which is what getattr returns for them. Anything else: getattr. */
#define MAX_SAFE 8
static PyObject *dict_safe[MAX_SAFE];
static int n_safe = 0;

static PyObject *inst_dict(PyObject *obj) {
    for (int i = 0; i < n_safe; i++)
        if ((PyObject *)Py_TYPE(obj) == dict_safe[i])
            return PyObject_GenericGetDict(obj, NULL);
    return NULL;
}


static long attr_long(PyObject *obj, PyObject *dict, PyObject *name) {
    PyObject *v = dict_attr(obj, dict, name);
    if (v == NULL)
        return -1;
    long r = PyLong_AsLong(v);
    Py_DECREF(v);
    return r;
}

static double attr_double(PyObject *obj, PyObject *dict, PyObject *name) {
    PyObject *v = dict_attr(obj, dict, name);
    if (v == NULL)
        return -1.0;
    double r = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return r;
}

/* --- named tuples of link/messages.py -------------------------------------------------- */

/* an instance of the tuple subclass cls holding items (references stolen): what
   tuple.__new__(cls, items) builds, without the Python-level __new__ */
static PyObject *ntuple(PyObject *cls, Py_ssize_t n, PyObject **items) {
    for (Py_ssize_t i = 0; i < n; i++) {
        if (items[i] == NULL) {
            for (Py_ssize_t j = 0; j < n; j++)
                Py_XDECREF(items[j]);
            return NULL;
        }
    }
    PyTypeObject *tp = (PyTypeObject *)cls;
    PyObject *obj = tp->tp_alloc(tp, n);
    if (obj == NULL) {
        for (Py_ssize_t j = 0; j < n; j++)
            Py_DECREF(items[j]);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        PyTuple_SET_ITEM(obj, i, items[i]);
    return obj;
}

static PyObject *floats(Py_ssize_t n, const double *v) {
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

/* --- configure ------------------------------------------------------------------------- */

PyDoc_STRVAR(configure_doc,
             "configure(kinds, quat_tol, type_mask, command_kinds, stats_class, plain)\n\n"
             "Set the five high-rate messages' layouts: kinds is a tuple of (id, crc_extra,\n"
             "struct format, stamp unit [s], named tuple class) in the order\n"
             "SET_ATTITUDE_TARGET, ATT_POS_MOCAP, PENDULUM_MARKER, ATTITUDE,\n"
             "LOCAL_POSITION_NED; the formats must be the ones this module decodes.\n"
             "plain: classes (the link end, pymavlink's instance and signing state) whose\n"
             "instances keep the attributes read here in their __dict__.");

static PyObject *configure(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *ks, *stats_cls, *plain;
    double tol;
    long mask;
    unsigned int cmds;
    if (!PyArg_ParseTuple(args, "O!dlIO!O!", &PyTuple_Type, &ks, &tol, &mask, &cmds, &PyType_Type,
                          &stats_cls, &PyTuple_Type, &plain))
        return NULL;
    if (PyTuple_GET_SIZE(plain) > MAX_SAFE) {
        PyErr_SetString(PyExc_ValueError, "configure: too many plain classes");
        return NULL;
    }
    PyObject *names[] = {s_stats, s_hot_mask, s_peer_system, s_state_component, s_state_ids,
                         s_signs, s_full, s_system_id, s_component_id, s_seq, s_src_system,
                         s_src_component, s_signing, s_sign_outgoing, s_cfeed, s_datagram,
                         s_mav_c, s_buf, s_buf_index};
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(plain); i++) {
        PyObject *cls = PyTuple_GET_ITEM(plain, i);
        if (!PyType_Check(cls)) {
            PyErr_SetString(PyExc_TypeError, "configure: plain must hold classes");
            return NULL;
        }
        for (size_t j = 0; j < sizeof names / sizeof names[0]; j++) {
            PyObject *a = PyObject_GetAttr(cls, names[j]);
            if (a == NULL) {
                PyErr_Clear();
                continue;
            }
            int data_descr = Py_TYPE(a)->tp_descr_set != NULL;
            Py_DECREF(a);
            if (data_descr) {
                PyErr_Format(PyExc_TypeError, "configure: %R.%U is a data descriptor", cls,
                             names[j]);
                return NULL;
            }
        }
    }
    PyMemberDef *defs[NF];
    for (int f = 0; f < NF; f++) {
        PyObject *descr = PyObject_GetAttr(stats_cls, field_names[f]);
        if (descr == NULL)
            return NULL;
        int ok = Py_IS_TYPE(descr, &PyMemberDescr_Type);
        defs[f] = ok ? ((PyMemberDescrObject *)descr)->d_member : NULL;
        Py_DECREF(descr);
        if (!ok || defs[f]->type != T_OBJECT_EX) {
            PyErr_SetString(PyExc_TypeError, "configure: the stats class must have slots");
            return NULL;
        }
    }
    if (PyTuple_GET_SIZE(ks) != NK) {
        PyErr_SetString(PyExc_ValueError, "configure: five message kinds expected");
        return NULL;
    }
    Kind tmp[NK];
    for (int k = 0; k < NK; k++) {
        unsigned long id;
        int extra;
        const char *fmt;
        double unit;
        PyObject *cls;
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(ks, k), "kisdO!", &id, &extra, &fmt, &unit,
                              &PyType_Type, &cls))
            return NULL;
        if (strcmp(fmt, FORMATS[k]) != 0) {
            PyErr_Format(PyExc_ValueError, "configure: message %lu has layout %s, not %s", id,
                         fmt, FORMATS[k]);
            return NULL;
        }
        if (!PyType_IsSubtype((PyTypeObject *)cls, &PyTuple_Type)) {
            PyErr_SetString(PyExc_TypeError, "configure: message classes must be named tuples");
            return NULL;
        }
        tmp[k].id = (uint32_t)id;
        tmp[k].extra = (uint8_t)extra;
        tmp[k].stamp_unit = unit;
        tmp[k].cls = cls;
    }
    for (int k = 0; k < NK; k++) {
        Py_INCREF(tmp[k].cls);
        if (configured)
            Py_DECREF(kinds[k].cls);
        kinds[k] = tmp[k];
    }
    for (int f = 0; f < NF; f++)
        fields[f] = defs[f];
    for (int i = 0; i < n_safe; i++)
        Py_DECREF(dict_safe[i]);
    n_safe = (int)PyTuple_GET_SIZE(plain);
    for (int i = 0; i < n_safe; i++)
        dict_safe[i] = Py_NewRef(PyTuple_GET_ITEM(plain, i));
    Py_INCREF(stats_cls);
    Py_XDECREF(stats_type);
    stats_type = (PyTypeObject *)stats_cls;
    quat_tol = tol;
    type_mask_ok = mask;
    command_mask = cmds;
    configured = 1;
    Py_RETURN_NONE;
}

/* --- feed ------------------------------------------------------------------------------ */

typedef struct {
    PyObject *end, *dict, *data, *tobj, *stats, *out;
    const uint8_t *buf;
    double t;
    unsigned long hot_mask;
    long peer_system, state_component;
    int signs;
} Ctx;

/* Python's `except Exception` around a frame: the frame counts as corrupted */
static int swallow(Ctx *c) {
    if (!PyErr_ExceptionMatches(PyExc_Exception))
        return -1;
    PyErr_Clear();
    return add_one(c->stats, F_CORRUPTED);
}

static int reject(Ctx *c, PyObject *reason) {
    PyObject *r = PyObject_CallMethodOneArg(c->end, s_reject, reason);
    if (r == NULL)
        return swallow(c);
    Py_DECREF(r);
    return 0;
}

/* the frame at [off, off + n) as the object the Python passes on: data itself when the
   datagram is that one frame, else data[off:off + n] */
static PyObject *frame_obj(Ctx *c, Py_ssize_t off, Py_ssize_t n, Py_ssize_t total) {
    if (off == 0 && n == total) {
        Py_INCREF(c->data);
        return c->data;
    }
    return PySequence_GetSlice(c->data, off, off + n);
}

/* the validators of link/validate.py: a message (new reference), or NULL with *why set
   to the refusal (no exception), or NULL with an exception */
static PyObject *validate(Ctx *c, int k, const uint8_t *p, int is_signed, PyObject **why) {
    PyObject *it[4];
    *why = NULL;
    switch (k) {
    case K_SAT: {
        long ts = p[36], tc = p[37], mask = p[38];
        long sid = attr_long(c->end, c->dict, s_system_id);
        if (sid == -1 && PyErr_Occurred())
            return NULL;
        long cid = attr_long(c->end, c->dict, s_component_id);
        if (cid == -1 && PyErr_Occurred())
            return NULL;
        if (ts != sid || (tc != cid && tc != 0)) {
            *why = r_not_for_us;
            return NULL;
        }
        if (mask != type_mask_ok) {
            *why = r_bad_type_mask;
            return NULL;
        }
        double r0 = f32(p + 20), q0 = f32(p + 24), y0 = f32(p + 28), th = f32(p + 32);
        if (!(isfinite(r0) && isfinite(q0) && isfinite(y0) && 0.0 <= th && th <= 1.0)) {
            *why = r_bad_value;
            return NULL;
        }
        double full = attr_double(c->end, c->dict, s_full);
        if (full == -1.0 && PyErr_Occurred())
            return NULL;
        double rates[3] = {r0, -q0, -y0};
        it[0] = PyLong_FromUnsignedLong(u32(p));
        it[1] = floats(3, rates);
        it[2] = PyFloat_FromDouble(th * full);
        it[3] = Py_NewRef(is_signed ? Py_True : Py_False);
        return ntuple(kinds[k].cls, 4, it);
    }
    case K_MOCAP: {
        double w = f32(p + 8), x = f32(p + 12), y = f32(p + 16), z = f32(p + 20);
        double px = f32(p + 24), py = f32(p + 28), pz = f32(p + 32);
        double nn = w * w + x * x + y * y + z * z;
        if (!(fabs(nn - 1.0) < quat_tol && isfinite(px) && isfinite(py) && isfinite(pz))) {
            *why = r_bad_value;
            return NULL;
        }
        double pos[3] = {py, px, -pz};
        double q[4] = {S_HALF * (w + z), S_HALF * (x + y), S_HALF * (x - y), S_HALF * (w - z)};
        it[0] = PyLong_FromUnsignedLongLong(u64(p));
        it[1] = floats(3, pos);
        it[2] = floats(4, q);
        return ntuple(kinds[k].cls, 3, it);
    }
    case K_MARK: {
        double x = f32(p + 8), y = f32(p + 12), z = f32(p + 16);
        long quality = p[20];
        if (quality && !(isfinite(x) && isfinite(y) && isfinite(z))) {
            *why = r_bad_value;
            return NULL;
        }
        double m[3] = {y, x, -z};
        it[0] = PyLong_FromUnsignedLongLong(u64(p));
        it[1] = floats(3, m);
        it[2] = PyLong_FromLong(quality);
        return ntuple(kinds[k].cls, 3, it);
    }
    case K_ATT: {
        double roll = f32(p + 4), pitch = f32(p + 8), yaw = f32(p + 12);
        double rs = f32(p + 16), ps = f32(p + 20), ys = f32(p + 24);
        if (!(isfinite(roll) && isfinite(pitch) && isfinite(yaw) && isfinite(rs) &&
              isfinite(ps) && isfinite(ys))) {
            *why = r_bad_value;
            return NULL;
        }
        /* frames.euler_zyx_to_quat, then frames.quat_ned_frd_to_o_flu */
        double cr = cos(0.5 * roll), sr = sin(0.5 * roll);
        double cp = cos(0.5 * pitch), sp = sin(0.5 * pitch);
        double cy = cos(0.5 * yaw), sy = sin(0.5 * yaw);
        double w = cr * cp * cy + sr * sp * sy;
        double x = sr * cp * cy - cr * sp * sy;
        double y = cr * sp * cy + sr * cp * sy;
        double z = cr * cp * sy - sr * sp * cy;
        double q[4] = {S_HALF * (w + z), S_HALF * (x + y), S_HALF * (x - y), S_HALF * (w - z)};
        double rates[3] = {rs, -ps, -ys};
        it[0] = PyLong_FromUnsignedLong(u32(p));
        it[1] = floats(4, q);
        it[2] = floats(3, rates);
        return ntuple(kinds[k].cls, 3, it);
    }
    case K_LPOS: {
        double x = f32(p + 4), y = f32(p + 8), z = f32(p + 12);
        double vx = f32(p + 16), vy = f32(p + 20), vz = f32(p + 24);
        if (!(isfinite(x) && isfinite(y) && isfinite(z) && isfinite(vx) && isfinite(vy) &&
              isfinite(vz))) {
            *why = r_bad_value;
            return NULL;
        }
        double pos[3] = {y, x, -z}, vel[3] = {vy, vx, -vz};
        it[0] = PyLong_FromUnsignedLong(u32(p));
        it[1] = floats(3, pos);
        it[2] = floats(3, vel);
        return ntuple(kinds[k].cls, 3, it);
    }
    }
    PyErr_SetString(PyExc_SystemError, "unknown message kind");
    return NULL;
}

static int kind_of(uint32_t id, unsigned long mask) {
    for (int k = 0; k < NK; k++)
        if (kinds[k].id == id)
            return (mask >> k) & 1 ? k : -1;
    return -1;
}

/* An unsigned frame of a dialect message the end has no handler for (end._unheard):
   counted as pymavlink's decode and _dispatch count it (corrupted for a bad CRC, else
   ignored as "unexpected"), 1; 0 if the id is not there; -1 with an exception */
static int unheard(Ctx *c, const uint8_t *d, uint32_t id) {
    PyObject *map = dict_attr(c->end, c->dict, s_unheard);
    if (map == NULL)
        return -1;
    PyObject *key = PyLong_FromUnsignedLong(id);
    PyObject *extra = key ? PyObject_GetItem(map, key) : NULL;
    Py_XDECREF(key);
    Py_DECREF(map);
    if (extra == NULL) {
        if (!PyErr_ExceptionMatches(PyExc_KeyError))
            return -1;
        PyErr_Clear();
        return 0;
    }
    if (!PyBytes_Check(extra) || PyBytes_GET_SIZE(extra) != 1) {
        Py_DECREF(extra);
        PyErr_SetString(PyExc_TypeError, "_unheard maps message ids to one CRC-extra byte");
        return -1;
    }
    uint8_t e = (uint8_t)PyBytes_AS_STRING(extra)[0];
    Py_DECREF(extra);
    Py_ssize_t mlen = d[1];
    uint16_t crc = crc_acc(d + 1, 9 + mlen, 0xFFFF);
    crc = crc_acc(&e, 1, crc);
    if (d[10 + mlen] != (crc & 0xFF) || d[11 + mlen] != (crc >> 8))
        return add_one(c->stats, F_CORRUPTED) < 0 ? -1 : 1;
    PyObject *r = PyObject_CallMethodOneArg(c->end, s_ignore, r_unexpected);
    if (r == NULL)
        return -1;
    Py_DECREF(r);
    return 1;
}

/* LinkEnd._feed_frame on the frame at [off, off + n) of c->data; 0, or -1 with an
   exception that Python's _feed_frame would raise too */
static int feed_frame(Ctx *c, Py_ssize_t off, Py_ssize_t n, Py_ssize_t total) {
    const uint8_t *d = c->buf + off;
    uint8_t flags = d[2];
    if (flags & 0xFE)
        return add_one(c->stats, F_CORRUPTED);
    uint32_t id = (uint32_t)d[7] | ((uint32_t)d[8] << 8) | ((uint32_t)d[9] << 16);
    int k = kind_of(id, c->hot_mask);
    if (k < 0) {
        int u = flags ? 0 : unheard(c, d, id);
        if (u != 0)
            return u < 0 ? -1 : 0;
        PyObject *f = frame_obj(c, off, n, total);
        if (f == NULL)
            return -1;
        PyObject *r = PyObject_CallMethodObjArgs(c->end, s_feed_pymavlink, f, c->tobj, c->out, NULL);
        Py_DECREF(f);
        if (r == NULL)
            return -1;
        Py_DECREF(r);
        return 0;
    }
    Py_ssize_t mlen = d[1];
    uint16_t crc = crc_acc(d + 1, 9 + mlen, 0xFFFF);
    crc = crc_acc(&kinds[k].extra, 1, crc);
    if (d[10 + mlen] != (crc & 0xFF) || d[11 + mlen] != (crc >> 8))
        return add_one(c->stats, F_CORRUPTED);
    int is_signed = 0;
    if (c->signs) {
        PyObject *f = frame_obj(c, off, n, total);
        if (f == NULL)
            return swallow(c);
        PyObject *idobj = PyLong_FromUnsignedLong(id);
        PyObject *r = idobj ? PyObject_CallMethodObjArgs(c->end, s_signature, f, idobj, NULL)
                            : NULL;
        Py_DECREF(f);
        Py_XDECREF(idobj);
        if (r == NULL)
            return swallow(c);
        if (r == Py_None) { /* refused and counted there */
            Py_DECREF(r);
            return 0;
        }
        is_signed = PyObject_IsTrue(r);
        Py_DECREF(r);
        if (is_signed < 0)
            return swallow(c);
    }
    if (c->peer_system && d[5] != c->peer_system)
        return reject(c, r_foreign_system);
    long comp = c->state_component;
    if (comp && d[6] != comp) {
        PyObject *ids = dict_attr(c->end, c->dict, s_state_ids);
        if (ids == NULL)
            return swallow(c);
        PyObject *idobj = PyLong_FromUnsignedLong(id);
        int in = idobj ? PySequence_Contains(ids, idobj) : -1;
        Py_DECREF(ids);
        Py_XDECREF(idobj);
        if (in < 0)
            return swallow(c);
        if (in)
            return reject(c, r_foreign_component);
    }
    if (!is_signed && c->signs && ((command_mask >> k) & 1))
        return reject(c, r_unsigned_command);
    uint8_t payload[128];
    Py_ssize_t size = SIZES[k], m = mlen < size ? mlen : size;
    memcpy(payload, d + 10, (size_t)m);
    memset(payload + m, 0, (size_t)(size - m));
    PyObject *why;
    PyObject *msg = validate(c, k, payload, is_signed, &why);
    if (msg == NULL) {
        if (why != NULL)
            return reject(c, why);
        return swallow(c);
    }
    /* delivered: the counters, then the message (outside Python's try) */
    double stamp = k == K_MOCAP || k == K_MARK ? (double)u64(payload) : (double)u32(payload);
    double age = c->t - stamp * kinds[k].stamp_unit;
    PyObject *st = c->stats;
    double sum, mx;
    if (add_one(st, F_DELIVERED) < 0 || ((sum = get_double(st, F_AGE_SUM)) == -1.0 &&
                                          PyErr_Occurred()) ||
        set_double(st, F_AGE_SUM, sum + age) < 0 || add_one(st, F_AGE_COUNT) < 0 ||
        ((mx = get_double(st, F_AGE_MAX)) == -1.0 && PyErr_Occurred()) ||
        (age > mx && set_double(st, F_AGE_MAX, age) < 0) || PyList_Append(c->out, msg) < 0) {
        Py_DECREF(msg);
        return -1;
    }
    Py_DECREF(msg);
    return 0;
}

PyDoc_STRVAR(feed_doc,
             "feed(end, data, t_arrival) -> list or None\n\n"
             "LinkEnd.feed for a datagram of whole MAVLink 2 frames, on an end whose\n"
             "parser holds no partial frame: the messages delivered, the end's stats\n"
             "updated as the Python path does. None if data is not whole frames (the\n"
             "caller's parser takes it) or t_arrival is not a number.");

static PyObject *feed(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "feed takes 3 arguments, got %zd", nargs);
        return NULL;
    }
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_cwire.configure() was not called");
        return NULL;
    }
    if (!(PyFloat_CheckExact(args[2]) || PyLong_CheckExact(args[2])))
        Py_RETURN_NONE;
    double t = PyFloat_AsDouble(args[2]);
    if (t == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(args[1], &view, PyBUF_SIMPLE) < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    const uint8_t *d = (const uint8_t *)view.buf;
    Py_ssize_t n = view.len;
    /* whole frames back to back (framing.frame_bounds), or None */
    int single = n >= 12 && d[0] == 0xFD && d[1] + (d[2] & 1 ? 25 : 12) == n;
    if (!single) {
        Py_ssize_t off = 0;
        if (n == 0)
            goto not_frames;
        while (off < n) {
            if (n - off < 12 || d[off] != 0xFD)
                goto not_frames;
            Py_ssize_t end = off + 12 + d[off + 1] + (d[off + 2] & 1 ? 13 : 0);
            if (end > n)
                goto not_frames;
            off = end;
        }
    }
    Ctx c = {args[0], NULL, args[1], args[2], NULL, NULL, d, t, 0, 0, 0, 0};
    PyObject *result = NULL;
    c.dict = inst_dict(c.end);
    if (c.dict == NULL && PyErr_Occurred())
        goto done;
    c.stats = dict_attr(c.end, c.dict, s_stats);
    if (c.stats == NULL)
        goto done;
    long v;
    if ((v = attr_long(c.end, c.dict, s_hot_mask)) == -1 && PyErr_Occurred())
        goto done;
    c.hot_mask = (unsigned long)v;
    if ((c.peer_system = attr_long(c.end, c.dict, s_peer_system)) == -1 && PyErr_Occurred())
        goto done;
    if ((c.state_component = attr_long(c.end, c.dict, s_state_component)) == -1 &&
        PyErr_Occurred())
        goto done;
    PyObject *signs = dict_attr(c.end, c.dict, s_signs);
    if (signs == NULL)
        goto done;
    c.signs = PyObject_IsTrue(signs);
    Py_DECREF(signs);
    if (c.signs < 0)
        goto done;
    c.out = PyList_New(0);
    if (c.out == NULL)
        goto done;
    if (single) {
        if (feed_frame(&c, 0, n, n) < 0)
            goto done;
    } else {
        PyObject *before = get_field(c.stats, F_CORRUPTED);
        if (before == NULL)
            goto done;
        Py_ssize_t off = 0;
        while (off < n) {
            Py_ssize_t len = 12 + d[off + 1] + (d[off + 2] & 1 ? 13 : 0);
            if (feed_frame(&c, off, len, n) < 0) {
                Py_DECREF(before);
                goto done;
            }
            off += len;
        }
        /* one per corrupted datagram */
        PyObject *one = PyLong_FromLong(1);
        PyObject *cap = one ? PyNumber_Add(before, one) : NULL;
        Py_XDECREF(one);
        Py_DECREF(before);
        if (cap == NULL)
            goto done;
        PyObject *now = get_field(c.stats, F_CORRUPTED);
        int more = now ? PyObject_RichCompareBool(now, cap, Py_GT) : -1;
        Py_XDECREF(now);
        if (more < 0 || (more && set_field(c.stats, F_CORRUPTED, cap) < 0)) {
            Py_DECREF(cap);
            goto done;
        }
        Py_DECREF(cap);
    }
    result = c.out;
    c.out = NULL;
done:
    Py_XDECREF(c.out);
    Py_XDECREF(c.stats);
    Py_XDECREF(c.dict);
    PyBuffer_Release(&view);
    return result;
not_frames:
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(feed_capture_doc,
             "feed_capture(end, data, t_arrival) -> tuple, list or None\n\n"
             "feed(), and where the datagram delivered exactly one motion capture, an\n"
             "ATT_POS_MOCAP then a PENDULUM_MARKER of the same time_usec, that capture as\n"
             "(time_usec, position_o, quat_o_flu, marker_o, quality) instead of the two\n"
             "messages (LinkEnd.feed_capture's Python twin, codec._capture, does the same\n"
             "on feed's list); else feed's list, or None where feed gives None or where\n"
             "LinkEnd.feed_capture would not take its C path (end._cfeed None, not\n"
             "datagram framing, a partial frame in the parser).");

/* LinkEnd.feed's (and feed_capture's) test for its C path: end._cfeed is not None,
   end._datagram, and end._mav's parser holds no partial frame (buf_index == len(buf));
   1, 0, or -1 with an exception */
static int capture_path(PyObject *end) {
    int ok = -1;
    PyObject *mav = NULL, *mdict = NULL, *buf = NULL, *v;
    PyObject *dict = inst_dict(end);
    if (dict == NULL && PyErr_Occurred())
        return -1;
    if ((v = dict_attr(end, dict, s_cfeed)) == NULL)
        goto done;
    ok = v != Py_None;
    Py_DECREF(v);
    if (ok) {
        ok = -1;
        if ((v = dict_attr(end, dict, s_datagram)) == NULL)
            goto done;
        ok = PyObject_IsTrue(v);
        Py_DECREF(v);
    }
    if (ok == 1) {
        ok = -1;
        if ((mav = dict_attr(end, dict, s_mav_c)) == NULL)
            goto done;
        mdict = inst_dict(mav);
        if (mdict == NULL && PyErr_Occurred())
            goto done;
        if ((v = dict_attr(mav, mdict, s_buf_index)) == NULL)
            goto done;
        buf = dict_attr(mav, mdict, s_buf);
        Py_ssize_t n = buf != NULL ? PyObject_Size(buf) : -1;
        PyObject *len = n >= 0 ? PyLong_FromSsize_t(n) : NULL;
        ok = len != NULL ? PyObject_RichCompareBool(v, len, Py_EQ) : -1;
        Py_XDECREF(len);
        Py_DECREF(v);
    }
done:
    Py_XDECREF(buf);
    Py_XDECREF(mdict);
    Py_XDECREF(mav);
    Py_XDECREF(dict);
    return ok;
}

static PyObject *feed_capture(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "feed_capture takes 3 arguments, got %zd", nargs);
        return NULL;
    }
    int path = capture_path(args[0]);
    if (path <= 0)
        return path < 0 ? NULL : Py_NewRef(Py_None);
    PyObject *out = feed(self, args, nargs);
    if (out == NULL || out == Py_None || PyList_GET_SIZE(out) != 2)
        return out;
    PyObject *pose = PyList_GET_ITEM(out, 0), *mark = PyList_GET_ITEM(out, 1);
    if ((PyObject *)Py_TYPE(pose) != kinds[K_MOCAP].cls ||
        (PyObject *)Py_TYPE(mark) != kinds[K_MARK].cls || PyTuple_GET_SIZE(pose) != 3 ||
        PyTuple_GET_SIZE(mark) != 3)
        return out;
    /* the stamps: ints this module built, compared as Python's == does */
    int same = PyObject_RichCompareBool(PyTuple_GET_ITEM(pose, 0), PyTuple_GET_ITEM(mark, 0), Py_EQ);
    if (same <= 0) {
        if (same < 0) {
            Py_DECREF(out);
            return NULL;
        }
        return out;
    }
    PyObject *cap = PyTuple_Pack(5, PyTuple_GET_ITEM(pose, 0), PyTuple_GET_ITEM(pose, 1),
                                 PyTuple_GET_ITEM(pose, 2), PyTuple_GET_ITEM(mark, 1),
                                 PyTuple_GET_ITEM(mark, 2));
    Py_DECREF(out);
    return cap;
}

PyDoc_STRVAR(feed_end_doc,
             "feed_end(end, data, t_arrival) -> list or None\n\n"
             "end.feed(data, t_arrival) where LinkEnd.feed takes its C path (end._cfeed\n"
             "not None, datagram framing, no partial frame in the parser, and feed()\n"
             "takes the data): the same list, counters and state; else None with nothing\n"
             "done (then LinkEnd.feed, the twin, takes it).");

static PyObject *feed_end(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "feed_end takes 3 arguments, got %zd", nargs);
        return NULL;
    }
    int path = capture_path(args[0]);
    if (path <= 0)
        return path < 0 ? NULL : Py_NewRef(Py_None);
    return feed(self, args, nargs);
}

/* --- packing --------------------------------------------------------------------------- */

/* The header fields of a pymavlink instance's next frame: 1 with mav.seq, srcSystem and
   srcComponent in *seq, *sys, *comp if it does not sign and each is in 0..255; 0 if the
   Python path must frame it (signing, a value struct refuses); -1 with an exception. */
static int mav_header(PyObject *mav, long *seq, long *sys, long *comp) {
    PyObject *dict = inst_dict(mav);
    if (dict == NULL && PyErr_Occurred())
        return -1;
    PyObject *signing = dict_attr(mav, dict, s_signing);
    if (signing == NULL)
        goto fail;
    PyObject *sdict = inst_dict(signing);
    PyObject *so = sdict != NULL || !PyErr_Occurred() ? dict_attr(signing, sdict, s_sign_outgoing)
                                                     : NULL;
    Py_XDECREF(sdict);
    Py_DECREF(signing);
    if (so == NULL)
        goto fail;
    int sign = PyObject_IsTrue(so);
    Py_DECREF(so);
    if (sign < 0)
        goto fail;
    *seq = *sys = *comp = -1;
    if (!sign && (((*seq = attr_long(mav, dict, s_seq)) == -1 && PyErr_Occurred()) ||
                  ((*sys = attr_long(mav, dict, s_src_system)) == -1 && PyErr_Occurred()) ||
                  ((*comp = attr_long(mav, dict, s_src_component)) == -1 && PyErr_Occurred())))
        goto fail;
    Py_XDECREF(dict);
    return !(sign || *seq < 0 || *seq > 255 || *sys < 0 || *sys > 255 || *comp < 0 ||
             *comp > 255);
fail:
    Py_XDECREF(dict);
    return -1;
}

/* One unsigned MAVLink 2 frame into buf (12 + 255 bytes): header, payload with its
   trailing zeros cut, CRC. Returns its length. */
static Py_ssize_t put_frame(uint8_t *buf, uint32_t id, uint8_t extra, const uint8_t *payload,
                            Py_ssize_t size, long seq, long sys, long comp) {
    Py_ssize_t len = size;
    while (len > 1 && payload[len - 1] == 0)
        len--;
    buf[0] = 0xFD;
    buf[1] = (uint8_t)len;
    buf[2] = 0;
    buf[3] = 0;
    buf[4] = (uint8_t)seq;
    buf[5] = (uint8_t)sys;
    buf[6] = (uint8_t)comp;
    buf[7] = (uint8_t)(id & 0xFF);
    buf[8] = (uint8_t)((id >> 8) & 0xFF);
    buf[9] = (uint8_t)(id >> 16);
    memcpy(buf + 10, payload, (size_t)len);
    uint16_t crc = crc_acc(buf + 1, 9 + len, 0xFFFF);
    crc = crc_acc(&extra, 1, crc);
    buf[10 + len] = (uint8_t)(crc & 0xFF);
    buf[11 + len] = (uint8_t)(crc >> 8);
    return 12 + len;
}

/* mav.seq = seq (0..255), into its safe dict where it has one; -1 with an exception */
static int set_seq(PyObject *mav, long seq) {
    PyObject *dict = inst_dict(mav);
    if (dict == NULL && PyErr_Occurred())
        return -1;
    PyObject *nseq = PyLong_FromLong(seq); /* (a small int: never fails) */
    int r = nseq == NULL ? -1
            : dict != NULL ? PyDict_SetItem(dict, s_seq, nseq)
                           : PyObject_SetAttr(mav, s_seq, nseq);
    Py_XDECREF(nseq);
    Py_XDECREF(dict);
    return r;
}

/* _wire.pack_frame for a pymavlink instance that does not sign: header, payload with its
   trailing zeros cut, CRC; mav.seq advanced. None if it signs. */
static PyObject *frame_payload(PyObject *mav, uint32_t id, uint8_t extra, const uint8_t *payload,
                               Py_ssize_t size) {
    long seq, sys, comp;
    int ok = mav_header(mav, &seq, &sys, &comp);
    if (ok <= 0) /* signing, or values struct refuses: the Python path says how */
        return ok < 0 ? NULL : Py_NewRef(Py_None);
    uint8_t buf[12 + 255];
    Py_ssize_t n = put_frame(buf, id, extra, payload, size, seq, sys, comp);
    if (set_seq(mav, (seq + 1) & 0xFF) < 0)
        return NULL;
    return PyBytes_FromStringAndSize((const char *)buf, n);
}

PyDoc_STRVAR(frame_doc,
             "frame(mav, msg_id, crc_extra, payload) -> bytes or None\n\n"
             "_wire.pack_frame for a pymavlink instance that does not sign (None if it\n"
             "signs): the same bytes, mav.seq advanced.");

static PyObject *frame(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "frame takes 4 arguments, got %zd", nargs);
        return NULL;
    }
    unsigned long id = PyLong_AsUnsignedLong(args[1]);
    if (id == (unsigned long)-1 && PyErr_Occurred())
        return NULL;
    long extra = PyLong_AsLong(args[2]);
    if (extra == -1 && PyErr_Occurred())
        return NULL;
    if (id > 0xFFFFFF || extra < 0 || extra > 255) {
        PyErr_SetString(PyExc_ValueError, "frame: msg_id or crc_extra out of range");
        return NULL;
    }
    if (!PyBytes_Check(args[3]) || PyBytes_GET_SIZE(args[3]) > 255 ||
        PyBytes_GET_SIZE(args[3]) < 1) {
        PyErr_SetString(PyExc_TypeError, "frame: payload must be 1..255 bytes");
        return NULL;
    }
    return frame_payload(args[0], (uint32_t)id, (uint8_t)extra,
                         (const uint8_t *)PyBytes_AS_STRING(args[3]), PyBytes_GET_SIZE(args[3]));
}

/* n exact floats of a tuple or list; 0 if it is not that (the Python path decides) */
static int exact_floats(PyObject *obj, Py_ssize_t n, double *out) {
    if (!(PyTuple_CheckExact(obj) || PyList_CheckExact(obj)) || PySequence_Fast_GET_SIZE(obj) != n)
        return 0;
    PyObject **items = PySequence_Fast_ITEMS(obj);
    for (Py_ssize_t i = 0; i < n; i++) {
        if (!PyFloat_CheckExact(items[i]))
            return 0;
        out[i] = PyFloat_AS_DOUBLE(items[i]);
    }
    return 1;
}

/* an exact int in [0, max]; 0 if it is not that */
static int exact_uint(PyObject *obj, unsigned long long max, unsigned long long *out) {
    if (!PyLong_CheckExact(obj))
        return 0;
    int overflow;
    long long v = PyLong_AsLongLongAndOverflow(obj, &overflow);
    if (v == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    if (overflow > 0) {
        unsigned long long u = PyLong_AsUnsignedLongLong(obj);
        if (u == (unsigned long long)-1 && PyErr_Occurred()) {
            PyErr_Clear();
            return 0;
        }
        if (u > max)
            return 0;
        *out = u;
        return 1;
    }
    if (overflow < 0 || v < 0 || (unsigned long long)v > max)
        return 0;
    *out = (unsigned long long)v;
    return 1;
}

PyDoc_STRVAR(pack_mocap_doc,
             "pack_mocap(mav, time_usec, position_o, quat_o_flu, crc) -> bytes or None\n\n"
             "LinkEnd.pack_mocap's frame for a non-signing pymavlink instance: position\n"
             "(ENU) and quaternion (FLU -> O) as NED and FRD -> NED, covariance[0] NaN.\n"
             "None for anything the Python path must handle.");

static PyObject *pack_mocap(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "pack_mocap takes 4 arguments, got %zd", nargs);
        return NULL;
    }
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_cwire.configure() was not called");
        return NULL;
    }
    unsigned long long usec;
    double p[3], q[4];
    if (!exact_uint(args[1], UINT64_MAX, &usec) || !exact_floats(args[2], 3, p) ||
        !exact_floats(args[3], 4, q))
        Py_RETURN_NONE;
    uint8_t payload[120];
    memset(payload, 0, sizeof payload);
    put_u64(payload, usec);
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double v[7] = {S_HALF * (w + z), S_HALF * (x + y), S_HALF * (x - y), S_HALF * (w - z),
                   p[1], p[0], -p[2]};
    for (int i = 0; i < 7; i++)
        if (put_f32(payload + 8 + 4 * i, v[i]) < 0)
            Py_RETURN_NONE;
    put_f32(payload + 36, NAN); /* covariance[0]: unknown; the other 20 are 0 */
    return frame_payload(args[0], kinds[K_MOCAP].id, kinds[K_MOCAP].extra, payload, 120);
}

PyDoc_STRVAR(pack_marker_doc,
             "pack_marker(mav, time_usec, marker_o, quality) -> bytes or None\n\n"
             "LinkEnd.pack_marker's frame for a non-signing pymavlink instance.");

static PyObject *pack_marker(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "pack_marker takes 4 arguments, got %zd", nargs);
        return NULL;
    }
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_cwire.configure() was not called");
        return NULL;
    }
    unsigned long long usec, quality;
    double m[3];
    if (!exact_uint(args[1], UINT64_MAX, &usec) || !exact_floats(args[2], 3, m) ||
        !exact_uint(args[3], 255, &quality))
        Py_RETURN_NONE;
    uint8_t payload[21];
    put_u64(payload, usec);
    double v[3] = {m[1], m[0], -m[2]};
    for (int i = 0; i < 3; i++)
        if (put_f32(payload + 8 + 4 * i, v[i]) < 0)
            Py_RETURN_NONE;
    payload[20] = (uint8_t)quality;
    return frame_payload(args[0], kinds[K_MARK].id, kinds[K_MARK].extra, payload, 21);
}

PyDoc_STRVAR(pack_command_doc,
             "pack_command(mav, time_boot_ms, omega_flu, a, inv_full, target_system,\n"
             "             target_component) -> bytes or None\n\n"
             "LinkEnd.pack_command's SET_ATTITUDE_TARGET frame for a non-signing pymavlink\n"
             "instance (identity attitude, the configured type mask, rates FLU -> FRD,\n"
             "thrust a * inv_full): the same bytes; None for anything else (not exact\n"
             "floats and ints, non-finite, a thrust to clip, a field out of range).");

static PyObject *pack_command(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_Format(PyExc_TypeError, "pack_command takes 7 arguments, got %zd", nargs);
        return NULL;
    }
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_cwire.configure() was not called");
        return NULL;
    }
    unsigned long long ms, ts, tc;
    double w[3];
    if (!exact_uint(args[1], UINT32_MAX, &ms) || !exact_floats(args[2], 3, w) ||
        !PyFloat_CheckExact(args[3]) || !PyFloat_CheckExact(args[4]) ||
        !exact_uint(args[5], 255, &ts) || !exact_uint(args[6], 255, &tc))
        Py_RETURN_NONE;
    double a = PyFloat_AS_DOUBLE(args[3]), inv = PyFloat_AS_DOUBLE(args[4]);
    if (!(isfinite(a) && isfinite(w[0]) && isfinite(w[1]) && isfinite(w[2]) && isfinite(inv)))
        Py_RETURN_NONE;
    double th = a * inv;
    if (!(th >= 0.0 && th <= 1.0)) /* clipped and counted by the Python */
        Py_RETURN_NONE;
    uint8_t payload[39];
    put_u32(payload, (uint32_t)ms);
    double v[8] = {1.0, 0.0, 0.0, 0.0, w[0], -w[1], -w[2], th};
    for (int i = 0; i < 8; i++)
        if (put_f32(payload + 4 + 4 * i, v[i]) < 0)
            Py_RETURN_NONE;
    payload[36] = (uint8_t)ts;
    payload[37] = (uint8_t)tc;
    payload[38] = (uint8_t)type_mask_ok;
    return frame_payload(args[0], kinds[K_SAT].id, kinds[K_SAT].extra, payload, 39);
}

PyDoc_STRVAR(crc_doc, "crc(data, extra) -> int\n\nThe MAVLink CRC of data, then the byte extra.");

static PyObject *crc(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer view;
    int extra;
    if (!PyArg_ParseTuple(args, "y*i", &view, &extra))
        return NULL;
    uint8_t e = (uint8_t)extra;
    uint16_t c = crc_acc((const uint8_t *)view.buf, view.len, 0xFFFF);
    c = crc_acc(&e, 1, c);
    PyBuffer_Release(&view);
    return PyLong_FromLong(c);
}

PyDoc_STRVAR(pack_capture_doc,
             "pack_capture(mav, time_usec, outputs, ip, iq, im, noise, row, quality) -> bytes or None\n\n"
             "One motion capture's datagram for a non-signing pymavlink instance: the\n"
             "MocapSampler.sample of the float64 plant outputs (position at ip, quaternion at\n"
             "iq, marker at im) with row `row` of the float64 noise block (rows of 10: position,\n"
             "error quaternion, marker), then LinkEnd.pack_mocap's and pack_marker's frames,\n"
             "mav.seq advanced twice. None for anything the Python path must handle.");

static PyObject *pack_capture(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 9) {
        PyErr_Format(PyExc_TypeError, "pack_capture takes 9 arguments, got %zd", nargs);
        return NULL;
    }
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_cwire.configure() was not called");
        return NULL;
    }
    unsigned long long usec, quality, ip, iq, im, row;
    double nz[10];
    if (!exact_uint(args[1], UINT64_MAX, &usec) || !exact_uint(args[3], PY_SSIZE_T_MAX, &ip) ||
        !exact_uint(args[4], PY_SSIZE_T_MAX, &iq) || !exact_uint(args[5], PY_SSIZE_T_MAX, &im) ||
        !exact_uint(args[7], PY_SSIZE_T_MAX, &row) || !exact_uint(args[8], 255, &quality))
        Py_RETURN_NONE;
    Py_buffer view;
    if (PyObject_GetBuffer(args[6], &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    const char *nfmt = view.format;
    if (view.itemsize != 8 || nfmt == NULL || nfmt[strlen(nfmt) - 1] != 'd' ||
        (nfmt[0] != 'd' && nfmt[0] != '<' && nfmt[0] != '=' && nfmt[0] != '@') ||
        (unsigned long long)(view.len / 8) / 10 <= row) {
        PyBuffer_Release(&view);
        Py_RETURN_NONE;
    }
    memcpy(nz, (const double *)view.buf + 10 * row, sizeof nz);
    PyBuffer_Release(&view);
    if (PyObject_GetBuffer(args[2], &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    unsigned long long n = (unsigned long long)(view.len / 8);
    const char *fmt = view.format;
    if (view.itemsize != 8 || fmt == NULL || fmt[strlen(fmt) - 1] != 'd' ||
        (fmt[0] != 'd' && fmt[0] != '<' && fmt[0] != '=' && fmt[0] != '@') || ip + 3 > n ||
        iq + 4 > n || im + 3 > n) {
        PyBuffer_Release(&view);
        Py_RETURN_NONE;
    }
    const double *o = (const double *)view.buf;
    /* MocapSampler.sample, operation for operation */
    double px = o[ip] + nz[0], py = o[ip + 1] + nz[1], pz = o[ip + 2] + nz[2];
    double w = o[iq], a = o[iq + 1], b = o[iq + 2], c = o[iq + 3];
    double ew = nz[3], ex = nz[4], ey = nz[5], ez = nz[6];
    double qw = w * ew - a * ex - b * ey - c * ez;
    double qx = w * ex + a * ew + b * ez - c * ey;
    double qy = w * ey - a * ez + b * ew + c * ex;
    double qz = w * ez + a * ey - b * ex + c * ew;
    double mx = o[im] + nz[7], my = o[im + 1] + nz[8], mz = o[im + 2] + nz[9];
    PyBuffer_Release(&view);
    /* pack_mocap's and pack_marker's payloads, both checked before either is framed */
    uint8_t pose[120], mark[21];
    memset(pose, 0, sizeof pose);
    put_u64(pose, usec);
    double v[7] = {S_HALF * (qw + qz), S_HALF * (qx + qy), S_HALF * (qx - qy),
                   S_HALF * (qw - qz), py,  px, -pz};
    for (int i = 0; i < 7; i++)
        if (put_f32(pose + 8 + 4 * i, v[i]) < 0)
            Py_RETURN_NONE;
    put_f32(pose + 36, NAN);
    put_u64(mark, usec);
    double u[3] = {my, mx, -mz};
    for (int i = 0; i < 3; i++)
        if (put_f32(mark + 8 + 4 * i, u[i]) < 0)
            Py_RETURN_NONE;
    mark[20] = (uint8_t)quality;
    /* both frames from one read of the header fields: frame_payload twice, the pose
       numbered seq and the marker seq + 1, mav.seq left at seq + 2 */
    long seq, sys, comp;
    int ok = mav_header(args[0], &seq, &sys, &comp);
    if (ok <= 0)
        return ok < 0 ? NULL : Py_NewRef(Py_None);
    uint8_t buf[2 * (12 + 255)];
    Py_ssize_t n1 = put_frame(buf, kinds[K_MOCAP].id, kinds[K_MOCAP].extra, pose, 120, seq, sys,
                              comp);
    Py_ssize_t n2 = put_frame(buf + n1, kinds[K_MARK].id, kinds[K_MARK].extra, mark, 21,
                              (seq + 1) & 0xFF, sys, comp);
    if (set_seq(args[0], (seq + 2) & 0xFF) < 0)
        return NULL;
    return PyBytes_FromStringAndSize((const char *)buf, n1 + n2);
}

static PyObject *s_mav, *s_k, *s_cidx, *s_noise_mv, *s_sent;

PyDoc_STRVAR(capture_doc,
             "capture(end, sampler, t, outputs, quality) -> bytes or None\n\n"
             "MocapSampler.capture(outputs, end, round(t * 1e6), quality) in one call, t a\n"
             "float [s] (time_usec = round(t * 1e6) as Python rounds a float: half to even;\n"
             "t not a float, or a product that is not finite: None): with k =\n"
             "sampler._k below the capacity of sampler._cidx (ip, iq, im, capacity),\n"
             "pack_capture(end._mav, time_usec, outputs, ip, iq, im, sampler._noise_mv, k,\n"
             "quality); if it packed, sampler._k = k + 1 and end.stats.sent += 2. None\n"
             "(nothing changed) wherever the sampler's own capture must say.");

/* The sampler's attributes straight from its __dict__ where that is what attribute
   access gives: a type with the generic getattr and setattr and no data descriptor of
   _k, _cidx or _noise_mv (checked once per type and version tag); else getattr. */
static PyTypeObject *sampler_tp;
static unsigned int sampler_version;
static int sampler_ok;

static int valid_version(PyTypeObject *tp) {
#ifdef Py_TPFLAGS_VALID_VERSION_TAG
    if (!PyType_HasFeature(tp, Py_TPFLAGS_VALID_VERSION_TAG))
        return 0;
#endif
    return tp->tp_version_tag != 0;
}

/* sampler's __dict__ (a new reference), or NULL (no exception): the generic access */
static PyObject *sampler_dict(PyObject *sampler) {
    PyTypeObject *tp = Py_TYPE(sampler);
    if (!(tp == sampler_tp && valid_version(tp) && tp->tp_version_tag == sampler_version)) {
        PyObject *names[3] = {s_k, s_cidx, s_noise_mv};
        int ok = tp->tp_getattro == PyObject_GenericGetAttr &&
                 tp->tp_setattro == PyObject_GenericSetAttr && tp->tp_dictoffset != 0;
        for (int i = 0; ok && i < 3; i++) {
            PyObject *d = _PyType_Lookup(tp, names[i]); /* borrowed; never raises */
            ok = d == NULL || Py_TYPE(d)->tp_descr_set == NULL;
        }
        sampler_tp = NULL;
        if (!valid_version(tp)) /* (a type without a version: checked each time) */
            return NULL;
        sampler_tp = tp;
        sampler_version = tp->tp_version_tag;
        sampler_ok = ok;
    }
    if (!sampler_ok)
        return NULL;
    PyObject *dict = PyObject_GenericGetDict(sampler, NULL);
    if (dict == NULL)
        PyErr_Clear();
    return dict;
}

static PyObject *capture(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "capture takes 5 arguments, got %zd", nargs);
        return NULL;
    }
    PyObject *end = args[0], *sampler = args[1], *out = NULL;
    PyObject *sdict = sampler_dict(sampler), *edict = NULL, *kobj = NULL, *cidx = NULL;
    PyObject *noise = NULL, *mav = NULL, *usec = NULL;
    if ((kobj = dict_attr(sampler, sdict, s_k)) == NULL ||
        (cidx = dict_attr(sampler, sdict, s_cidx)) == NULL)
        goto done;
    if (!PyLong_CheckExact(kobj) || !PyTuple_CheckExact(cidx) || PyTuple_GET_SIZE(cidx) != 4) {
        PyErr_SetString(PyExc_TypeError, "capture: sampler._k an int, _cidx a tuple of 4");
        goto done;
    }
    int below = PyObject_RichCompareBool(kobj, PyTuple_GET_ITEM(cidx, 3), Py_LT);
    if (below <= 0) { /* the noise block is exhausted: the sampler's capture raises */
        if (below == 0)
            out = Py_NewRef(Py_None);
        goto done;
    }
    long long kv = PyLong_AsLongLong(kobj);
    if (kv == -1 && PyErr_Occurred()) { /* no row of any block: the Python path says */
        PyErr_Clear();
        out = Py_NewRef(Py_None);
        goto done;
    }
    /* round(t * 1e6): float.__round__ without ndigits, step for step */
    double x = PyFloat_CheckExact(args[2]) ? PyFloat_AS_DOUBLE(args[2]) * 1e6 : NAN;
    if (!isfinite(x)) { /* (round raises for these: the Python path) */
        out = Py_NewRef(Py_None);
        goto done;
    }
    double rounded = round(x);
    if (fabs(x - rounded) == 0.5)
        rounded = 2.0 * round(x / 2.0);
    edict = inst_dict(end);
    if ((edict == NULL && PyErr_Occurred()) || (usec = PyLong_FromDouble(rounded)) == NULL ||
        (noise = dict_attr(sampler, sdict, s_noise_mv)) == NULL ||
        (mav = dict_attr(end, edict, s_mav)) == NULL)
        goto done;
    PyObject *pargs[9] = {mav,
                          usec,
                          args[3],
                          PyTuple_GET_ITEM(cidx, 0),
                          PyTuple_GET_ITEM(cidx, 1),
                          PyTuple_GET_ITEM(cidx, 2),
                          noise,
                          kobj,
                          args[4]};
    out = pack_capture(self, pargs, 9);
    if (out == NULL || out == Py_None)
        goto done;
    /* packed: the counters, as LinkEnd.pack_capture and MocapSampler.capture keep them */
    PyObject *k1 = PyLong_FromLongLong(kv + 1);
    int bad = k1 == NULL || (sdict != NULL ? PyDict_SetItem(sdict, s_k, k1)
                                           : PyObject_SetAttr(sampler, s_k, k1)) < 0;
    Py_XDECREF(k1);
    PyObject *stats = bad ? NULL : dict_attr(end, edict, s_stats);
    PyObject *sent = stats ? get_field(stats, F_SENT) : NULL;
    PyObject *two = sent ? PyLong_FromLong(2) : NULL;
    PyObject *sum = two ? PyNumber_Add(sent, two) : NULL;
    bad = sum == NULL || set_field(stats, F_SENT, sum) < 0;
    Py_XDECREF(stats);
    Py_XDECREF(sent);
    Py_XDECREF(two);
    Py_XDECREF(sum);
    if (bad)
        Py_CLEAR(out);
done:
    Py_XDECREF(sdict);
    Py_XDECREF(edict);
    Py_XDECREF(kobj);
    Py_XDECREF(cidx);
    Py_XDECREF(noise);
    Py_XDECREF(mav);
    Py_XDECREF(usec);
    return out;
}

/* --- ArduPilot's JSON state reply (flypend.link.ardupilot_json.pack_state_at) ---------- */

/* The shortest decimal digits of a double, for its repr: D * 10^-p with the fewest
   digits that reads back as x (inside x's rounding interval: the midpoints to its
   neighbours, included for an even significand as round-half-even reads them), the
   nearest to x of those. Exact in 128-bit integers for 1e-5 <= x < 2^54 (the JSON
   reply's values); 0 elsewhere, for a tie, or for a subnormal: the caller then asks
   CPython's dtoa (PyOS_double_to_string), as also without a 128-bit integer type. */
#ifdef __SIZEOF_INT128__
static unsigned __int128 pow10_u128[22];

static void init_pow10(void) {
    pow10_u128[0] = 1;
    for (int k = 1; k < 22; k++)
        pow10_u128[k] = pow10_u128[k - 1] * 10u;
}

static int shortest_digits(double x, uint64_t *digits, int *p_out) {
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    uint64_t mant = bits & ((1ull << 52) - 1);
    int expo = (int)((bits >> 52) & 0x7ff);
    if (expo == 0 || expo == 0x7ff)
        return 0;
    uint64_t m = mant | (1ull << 52);
    int b = expo - 1023; /* floor(log2(x)) */
    if (b > 53)
        return 0;
    /* floor(log10(x)) is k or k + 1 (log10(x) lies within 0.302 of b * log10(2)) */
    int k = (int)floor(b * 0.30102999566398120);
    int p = 16 - k; /* 17 or 18 digits: finer than any rounding interval of x */
    if (k < -5 || p > 21)
        return 0;
    int s = 54 - b; /* x = 4m * 2^-s */
    unsigned __int128 ten = pow10_u128[p];
    unsigned __int128 lo = ((unsigned __int128)(4 * m - (mant == 0 && expo > 1 ? 1 : 2))) * ten;
    unsigned __int128 hi = ((unsigned __int128)(4 * m + 2)) * ten;
    unsigned __int128 one = (unsigned __int128)1 << s;
    uint64_t dmin, dmax;
    if (m % 2 == 0) { /* the interval's ends read back as x */
        dmin = (uint64_t)((lo + one - 1) >> s);
        dmax = (uint64_t)(hi >> s);
    } else {
        dmin = (uint64_t)((lo >> s) + 1);
        dmax = (uint64_t)((hi - 1) >> s);
    }
    if (dmin > dmax)
        return 0; /* (cannot happen: 10^-p is finer than the interval) */
    while (p > 0) { /* one digit fewer while a candidate is left */
        uint64_t a = (dmin + 9) / 10, c = dmax / 10;
        if (a > c)
            break;
        dmin = a, dmax = c, p--;
    }
    /* the nearest to x * 10^p of the candidates dmin..dmax */
    unsigned __int128 num = ((unsigned __int128)(4 * m)) * pow10_u128[p];
    uint64_t r = (uint64_t)(num >> s);
    unsigned __int128 rem = num & (one - 1), half = one >> 1;
    if (rem > half)
        r++;
    else if (rem == half)
        return 0; /* a tie: dtoa decides */
    *digits = r < dmin ? dmin : r > dmax ? dmax : r;
    *p_out = p;
    return 1;
}
#else
static void init_pow10(void) {}

static int shortest_digits(double x, uint64_t *digits, int *p_out) {
    (void)x, (void)digits, (void)p_out;
    return 0;
}
#endif

/* "00" to "99": the two decimal digits of each number below 100. */
static const char digit_pairs[201] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839"
    "40414243444546474849505152535455565758596061626364656667686970717273747576777879"
    "8081828384858687888990919293949596979899";

/* The number of decimal digits of m > 0 (1 to 20). */
static int digit_count(uint64_t m) {
    static const uint64_t pow10_u64[20] = {
        1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull, 1000000ull, 10000000ull,
        100000000ull, 1000000000ull, 10000000000ull, 100000000000ull, 1000000000000ull,
        10000000000000ull, 100000000000000ull, 1000000000000000ull, 10000000000000000ull,
        100000000000000000ull, 1000000000000000000ull, 10000000000000000000ull,
    };
    int n = 17; /* the usual: a double's 15 to 17 digits */
    while (n > 1 && m < pow10_u64[n - 1])
        n--;
    while (n < 20 && m >= pow10_u64[n])
        n++;
    return n;
}

/* repr(x) of a finite double x into out (at most 24 characters; returns how many), as
   PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL) writes it (float_repr): the
   shortest digits that read back as x, the nearest to x of those, then pystrtod.c's
   layout for 'r': an exponent (signed, at least two digits) when the decimal point's
   place is <= -4 or > 16, else fixed, with ".0" for an integer. -1 with an exception
   set if dtoa fails. */
static int json_repr(double x, char *out) {
    uint64_t m;
    int p;
    char *o = out;
    double ax = fabs(x);
    if (ax == 0.0) { /* repr's "0.0" and "-0.0" */
        static const char zero[] = "-0.0";
        int neg = signbit(x) != 0;
        memcpy(out, zero + 1 - neg, (size_t)(3 + neg));
        return 3 + neg;
    }
    if (!shortest_digits(ax, &m, &p)) {
        char *r = PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
        if (r == NULL)
            return -1;
        size_t n = strlen(r);
        if (n > 24) {
            PyMem_Free(r);
            PyErr_SetString(PyExc_RuntimeError, "json_repr: a repr longer than 24");
            return -1;
        }
        memcpy(out, r, n);
        PyMem_Free(r);
        return (int)n;
    }
    if (signbit(x))
        *o++ = '-';
    while (m % 10 == 0) { /* (no trailing zero is left by the shortening; kept safe) */
        m /= 10;
        p--;
    }
    char digits[20];
    int n = digit_count(m);
    int i = n;
    while (m >= 100) { /* two digits a step, from the last */
        unsigned d = (unsigned)(m % 100);
        m /= 100;
        i -= 2;
        digits[i] = digit_pairs[2 * d];
        digits[i + 1] = digit_pairs[2 * d + 1];
    }
    if (m >= 10) {
        digits[i - 2] = digit_pairs[2 * m];
        digits[i - 1] = digit_pairs[2 * m + 1];
    } else {
        digits[i - 1] = (char)('0' + m);
    }
    int decpt = n - p; /* x = 0.d1d2...dn * 10^decpt */
    if (decpt <= -4 || decpt > 16) {
        *o++ = digits[0];
        if (n > 1) {
            *o++ = '.';
            memcpy(o, digits + 1, (size_t)(n - 1));
            o += n - 1;
        }
        int ex = decpt - 1;
        *o++ = 'e';
        *o++ = ex < 0 ? '-' : '+';
        if (ex < 0)
            ex = -ex;
        if (ex >= 100) {
            *o++ = (char)('0' + ex / 100);
            ex %= 100;
        }
        *o++ = (char)('0' + ex / 10);
        *o++ = (char)('0' + ex % 10);
    } else if (decpt <= 0) {
        *o++ = '0';
        *o++ = '.';
        memset(o, '0', (size_t)(-decpt));
        o += -decpt;
        memcpy(o, digits, (size_t)n);
        o += n;
    } else if (decpt < n) {
        memcpy(o, digits, (size_t)decpt);
        o += decpt;
        *o++ = '.';
        memcpy(o, digits + decpt, (size_t)(n - decpt));
        o += n - decpt;
    } else {
        memcpy(o, digits, (size_t)n);
        o += n;
        memset(o, '0', (size_t)(decpt - n));
        o += decpt - n;
        *o++ = '.';
        *o++ = '0';
    }
    return (int)(o - out);
}

static const char json_repr_doc[] =
    "json_repr(x) -> str\n\n"
    "repr(x) of a finite float as pack_json_state writes each value (the shortest\n"
    "digits in exact 128-bit integers where they fit, else CPython's dtoa; tested\n"
    "against repr). ValueError for a value that is not finite.";

static PyObject *json_repr_py(PyObject *self, PyObject *arg) {
    double x = PyFloat_AsDouble(arg);
    if (x == -1.0 && PyErr_Occurred())
        return NULL;
    if (!isfinite(x)) {
        PyErr_SetString(PyExc_ValueError, "json_repr: the value is not finite");
        return NULL;
    }
    char buf[32];
    int n = json_repr(x, buf);
    return n < 0 ? NULL : PyUnicode_FromStringAndSize(buf, n);
}

/* The reply's template around its 17 values (ardupilot_json._STATE_FORMAT). */
static const char *const json_state_sep[18] = {
    "\n{\"timestamp\":", ",\"imu\":{\"gyro\":[", ",", ",", "],\"accel_body\":[", ",", ",",
    "]},\"position\":[", ",", ",", "],\"velocity\":[", ",", ",", "],\"quaternion\":[", ",", ",", ",",
    "]}\n",
};

static const char pack_json_state_doc[] =
    "pack_json_state(t, v, gyro, accel, position, velocity, quat) -> bytes or None\n\n"
    "flypend.link.ardupilot_json.pack_state_at in C, byte for byte (each value as repr\n"
    "writes a float: json_repr). None, for the Python twin to answer, unless v is a\n"
    "list, the vectors' places are inside it, and t and the 16 values are finite floats.";

static PyObject *pack_json_state(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "pack_json_state takes 7 arguments");
        return NULL;
    }
    PyObject *lst = args[1];
    if (!PyFloat_CheckExact(args[0]) || !PyList_CheckExact(lst))
        Py_RETURN_NONE;
    static const Py_ssize_t width[5] = {3, 3, 3, 3, 4};
    Py_ssize_t at[5], len = PyList_GET_SIZE(lst);
    for (int k = 0; k < 5; k++) {
        if (!PyLong_CheckExact(args[2 + k]))
            Py_RETURN_NONE;
        at[k] = PyLong_AsSsize_t(args[2 + k]);
        if (at[k] == -1 && PyErr_Occurred()) {
            PyErr_Clear();
            Py_RETURN_NONE;
        }
        if (at[k] < 0 || at[k] > len - width[k])
            Py_RETURN_NONE;
    }
    double in[16];
    int n = 0;
    for (int k = 0; k < 5; k++) {
        for (Py_ssize_t j = 0; j < width[k]; j++) {
            PyObject *item = PyList_GET_ITEM(lst, at[k] + j);
            if (!PyFloat_CheckExact(item))
                Py_RETURN_NONE;
            in[n++] = PyFloat_AS_DOUBLE(item);
        }
    }
    const double *g = in, *a = in + 3, *p = in + 6, *u = in + 9, *q = in + 12;
    double w = q[0], x = q[1], y = q[2], z = q[3];
    /* the frames of ardupilot_json.pack_state_at: FRD rates and force, NED, q_ned_frd */
    double val[17] = {
        PyFloat_AS_DOUBLE(args[0]),
        g[0], -g[1], -g[2],
        a[0], -a[1], -a[2],
        p[1], p[0], -p[2],
        u[1], u[0], -u[2],
        S_HALF * (w + z), S_HALF * (x + y), S_HALF * (x - y), S_HALF * (w - z),
    };
    for (int k = 0; k < 17; k++)
        if (!isfinite(val[k]))
            Py_RETURN_NONE;
    char buf[1024];
    size_t used = 0;
    for (int k = 0; k < 18; k++) {
        size_t m = strlen(json_state_sep[k]);
        memcpy(buf + used, json_state_sep[k], m);
        used += m;
        if (k == 17)
            break;
        if (used + 32 > sizeof buf) { /* a float's repr is at most 24 characters */
            PyErr_SetString(PyExc_RuntimeError, "pack_json_state: reply too long");
            return NULL;
        }
        int w = json_repr(val[k], buf + used);
        if (w < 0)
            return NULL;
        used += (size_t)w;
    }
    return PyBytes_FromStringAndSize(buf, (Py_ssize_t)used);
}

/* --- ArduPilot's servo packets (link/ardupilot_json.py) -------------------------------- */

static PyObject *s_counts, *s_last_count, *s_received, *s_lost, *s_kind_key[4];

/* counts[key] += n, as a Counter's: a missing key counts 0 (its insertion order kept) */
static int count_add(PyObject *counts, PyObject *key, PyObject *n) {
    PyObject *old = PyDict_GetItemWithError(counts, key);
    if (old == NULL && PyErr_Occurred())
        return -1;
    PyObject *sum = old == NULL ? Py_NewRef(n) : PyNumber_Add(old, n);
    if (sum == NULL)
        return -1;
    int rc = PyDict_SetItem(counts, key, sum);
    Py_DECREF(sum);
    return rc;
}

static const char servo_motors_doc[] =
    "servo_motors(rx, data, at, kinds) -> (kind, frame_rate, frame_count, motors) or None\n\n"
    "flypend.link.ardupilot_json.ServoReceiver.motors(data, at) of the receiver rx in C:\n"
    "its classify(data, checked=True) (rx.counts and rx.last_count updated as there) and\n"
    "pwm_to_unit of the fields at the 4 places at. kinds: (FIRST, NEW, DUPLICATE, RESET).\n"
    "None, with rx untouched, for the Python twin to answer, unless data is bytes of a\n"
    "servo packet's layout (magic and length), at 4 ints that are channel places\n"
    "(3 <= i < 3 + channels), rx.counts a dict whose counts it touches are ints and\n"
    "rx.last_count None or an int in [0, 2**32).";

static PyObject *servo_motors(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "servo_motors takes 4 arguments");
        return NULL;
    }
    PyObject *rx = args[0], *data = args[1], *at = args[2], *kinds = args[3];
    if (!PyBytes_CheckExact(data) || !PyTuple_CheckExact(at) || PyTuple_GET_SIZE(at) != 4 ||
        !PyTuple_CheckExact(kinds) || PyTuple_GET_SIZE(kinds) != 4)
        Py_RETURN_NONE;
    const uint8_t *d = (const uint8_t *)PyBytes_AS_STRING(data);
    Py_ssize_t n = PyBytes_GET_SIZE(data), channels;
    if (n == 40 && d[0] == 0x1A && d[1] == 0x48) /* MAGIC_16 = 18458 */
        channels = 16;
    else if (n == 72 && d[0] == 0x81 && d[1] == 0x73) /* MAGIC_32 = 29569 */
        channels = 32;
    else
        Py_RETURN_NONE;
    long place[4];
    for (int k = 0; k < 4; k++) {
        PyObject *i = PyTuple_GET_ITEM(at, k);
        if (!PyLong_CheckExact(i))
            Py_RETURN_NONE;
        int over;
        place[k] = PyLong_AsLongAndOverflow(i, &over);
        if (over || (place[k] == -1 && PyErr_Occurred())) {
            PyErr_Clear();
            Py_RETURN_NONE;
        }
        if (place[k] < 3 || place[k] >= 3 + channels)
            Py_RETURN_NONE;
    }
    PyObject *counts = PyObject_GetAttr(rx, s_counts);
    if (counts == NULL)
        return NULL;
    PyObject *last_obj = NULL, *out = NULL, *count_obj = NULL;
    if (!PyDict_Check(counts))
        goto none;
    last_obj = PyObject_GetAttr(rx, s_last_count);
    if (last_obj == NULL)
        goto fail;
    int have_last = last_obj != Py_None;
    uint32_t last = 0;
    if (have_last) {
        if (!PyLong_CheckExact(last_obj))
            goto none;
        int over;
        long long v = PyLong_AsLongLongAndOverflow(last_obj, &over);
        if (over || (v == -1 && PyErr_Occurred())) {
            PyErr_Clear();
            goto none;
        }
        if (v < 0 || v > 0xFFFFFFFFLL)
            goto none;
        last = (uint32_t)v;
    }
    uint32_t count = u32(d + 4);
    int rate = d[2] | d[3] << 8;
    uint32_t lost = 0;
    int kind; /* 0 FIRST, 1 NEW, 2 DUPLICATE, 3 RESET: ServoReceiver.classify's rules */
    if (!have_last)
        kind = 0;
    else if (count == last)
        kind = 2;
    else if (count == (uint32_t)(last + 1u))
        kind = 1;
    else if (count < last && last - count < 0x80000000u)
        kind = 3;
    else {
        kind = 1;
        lost = count - last - 1u; /* (count - last - 1) % 2**32 */
    }
    /* the counts it adds to must be ints (a Counter's), so that nothing fails halfway */
    PyObject *keys[3] = {s_received, s_kind_key[kind], s_lost};
    for (int k = 0; k < 3; k++) {
        PyObject *v = PyDict_GetItemWithError(counts, keys[k]);
        if (v == NULL && PyErr_Occurred())
            goto fail;
        if (v != NULL && !PyLong_CheckExact(v))
            goto none;
    }
    double u[4];
    for (int k = 0; k < 4; k++) {
        const uint8_t *p = d + 8 + 2 * (place[k] - 3);
        /* pwm_to_unit: (pwm - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US), clipped to [0, 1] */
        double x = (double)((long)(p[0] | p[1] << 8) - 1000L) / 1000.0;
        u[k] = x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
    }
    count_obj = PyLong_FromUnsignedLong(count);
    if (count_obj == NULL)
        goto fail;
    PyObject *one = PyLong_FromLong(1), *lost_obj = PyLong_FromUnsignedLong(lost);
    if (one == NULL || lost_obj == NULL) {
        Py_XDECREF(one);
        Py_XDECREF(lost_obj);
        goto fail;
    }
    int rc = count_add(counts, s_received, one);
    if (rc == 0)
        rc = PyObject_SetAttr(rx, s_last_count, count_obj);
    if (rc == 0)
        rc = count_add(counts, s_kind_key[kind], one);
    if (rc == 0)
        rc = count_add(counts, s_lost, lost_obj);
    Py_DECREF(one);
    Py_DECREF(lost_obj);
    if (rc < 0)
        goto fail;
    PyObject *motors = floats(4, u);
    if (motors == NULL)
        goto fail;
    PyObject *rate_obj = PyLong_FromLong(rate);
    if (rate_obj == NULL) {
        Py_DECREF(motors);
        goto fail;
    }
    out = PyTuple_New(4);
    if (out == NULL) {
        Py_DECREF(motors);
        Py_DECREF(rate_obj);
        goto fail;
    }
    PyTuple_SET_ITEM(out, 0, Py_NewRef(PyTuple_GET_ITEM(kinds, kind)));
    PyTuple_SET_ITEM(out, 1, rate_obj);
    PyTuple_SET_ITEM(out, 2, count_obj);
    count_obj = NULL;
    PyTuple_SET_ITEM(out, 3, motors);
    Py_DECREF(counts);
    Py_DECREF(last_obj);
    return out;
none:
    Py_DECREF(counts);
    Py_XDECREF(last_obj);
    Py_RETURN_NONE;
fail:
    Py_DECREF(counts);
    Py_XDECREF(last_obj);
    Py_XDECREF(count_obj);
    return NULL;
}

static const char servo_ok_doc[] =
    "servo_ok(data) -> bool\n\n"
    "True if data (bytes) passes flypend.link.ardupilot_json.ServoCheck: a servo packet's\n"
    "magic and length, and a frame_rate in [MIN_FRAME_RATE_HZ, MAX_FRAME_RATE_HZ]\n"
    "(50, 10000); False for anything else (the Python check names the reason).";

static PyObject *servo_ok(PyObject *self, PyObject *data) {
    if (!PyBytes_CheckExact(data))
        Py_RETURN_FALSE;
    const uint8_t *d = (const uint8_t *)PyBytes_AS_STRING(data);
    Py_ssize_t n = PyBytes_GET_SIZE(data);
    if (!((n == 40 && d[0] == 0x1A && d[1] == 0x48) || (n == 72 && d[0] == 0x81 && d[1] == 0x73)))
        Py_RETURN_FALSE;
    int rate = d[2] | d[3] << 8;
    return PyBool_FromLong(rate >= 50 && rate <= 10000);
}

static PyMethodDef methods[] = {
    {"configure", configure, METH_VARARGS, configure_doc},
    {"feed", (PyCFunction)(void (*)(void))feed, METH_FASTCALL, feed_doc},
    {"feed_capture", (PyCFunction)(void (*)(void))feed_capture, METH_FASTCALL,
     feed_capture_doc},
    {"feed_end", (PyCFunction)(void (*)(void))feed_end, METH_FASTCALL, feed_end_doc},
    {"frame", (PyCFunction)(void (*)(void))frame, METH_FASTCALL, frame_doc},
    {"pack_mocap", (PyCFunction)(void (*)(void))pack_mocap, METH_FASTCALL, pack_mocap_doc},
    {"pack_marker", (PyCFunction)(void (*)(void))pack_marker, METH_FASTCALL, pack_marker_doc},
    {"pack_command", (PyCFunction)(void (*)(void))pack_command, METH_FASTCALL,
     pack_command_doc},
    {"crc", crc, METH_VARARGS, crc_doc},
    {"pack_capture", (PyCFunction)(void (*)(void))pack_capture, METH_FASTCALL, pack_capture_doc},
    {"capture", (PyCFunction)(void (*)(void))capture, METH_FASTCALL, capture_doc},
    {"pack_json_state", (PyCFunction)(void (*)(void))pack_json_state, METH_FASTCALL,
     pack_json_state_doc},
    {"json_repr", json_repr_py, METH_O, json_repr_doc},
    {"servo_ok", servo_ok, METH_O, servo_ok_doc},
    {"servo_motors", (PyCFunction)(void (*)(void))servo_motors, METH_FASTCALL,
     servo_motors_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_cwire",
    "The fast wire path of LinkEnd in C (see link/codec.py).", -1, methods,
};

#define INTERN(var, text)                                                                      \
    do {                                                                                       \
        if ((var = PyUnicode_InternFromString(text)) == NULL)                                  \
            return NULL;                                                                       \
    } while (0)

PyMODINIT_FUNC PyInit__cwire(void) {
    init_pow10();
    S_HALF = sqrt(0.5);
    crc_init();
    INTERN(s_stats, "stats");
    INTERN(s_hot_mask, "_hot_mask");
    INTERN(s_peer_system, "peer_system");
    INTERN(s_state_component, "_state_component");
    INTERN(s_state_ids, "_state_ids");
    INTERN(s_signs, "_signs");
    INTERN(s_full, "_full");
    INTERN(s_system_id, "system_id");
    INTERN(s_component_id, "component_id");
    INTERN(s_reject, "_reject");
    INTERN(s_unheard, "_unheard");
    INTERN(s_ignore, "_ignore");
    INTERN(s_signature, "_signature");
    INTERN(s_feed_pymavlink, "_feed_pymavlink");
    INTERN(field_names[F_CORRUPTED], "corrupted");
    INTERN(field_names[F_DELIVERED], "delivered");
    INTERN(field_names[F_AGE_SUM], "stamp_age_sum_s");
    INTERN(field_names[F_AGE_COUNT], "stamp_age_count");
    INTERN(field_names[F_AGE_MAX], "stamp_age_max_s");
    INTERN(field_names[F_SENT], "sent");
    INTERN(s_seq, "seq");
    INTERN(s_mav, "_mav");
    INTERN(s_k, "_k");
    INTERN(s_cidx, "_cidx");
    INTERN(s_noise_mv, "_noise_mv");
    INTERN(s_sent, "sent");
    INTERN(s_cfeed, "_cfeed");
    INTERN(s_mav_c, "_mav");
    INTERN(s_datagram, "_datagram");
    INTERN(s_buf, "buf");
    INTERN(s_buf_index, "buf_index");
    INTERN(s_src_system, "srcSystem");
    INTERN(s_src_component, "srcComponent");
    INTERN(s_signing, "signing");
    INTERN(s_sign_outgoing, "sign_outgoing");
    INTERN(r_foreign_system, "foreign_system");
    INTERN(r_unexpected, "unexpected");
    INTERN(r_foreign_component, "foreign_component");
    INTERN(r_unsigned_command, "unsigned_command");
    INTERN(r_not_for_us, "not_for_us");
    INTERN(r_bad_type_mask, "bad_type_mask");
    INTERN(r_bad_value, "bad_value");
    INTERN(s_counts, "counts");
    INTERN(s_last_count, "last_count");
    INTERN(s_received, "received");
    INTERN(s_lost, "lost");
    INTERN(s_kind_key[0], "first");
    INTERN(s_kind_key[1], "new");
    INTERN(s_kind_key[2], "duplicate");
    INTERN(s_kind_key[3], "reset");
    return PyModule_Create(&module);
}
