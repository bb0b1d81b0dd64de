/* Attribute access of the C kernels without CPython's generic look-ups, where that is
 * what attribute access gives: the names in object slots (read and written at their
 * offsets) or in the instance __dict__, checked once per type and version tag.
 *
 * Included by controllers/_kernels.c and harness/core/_cplant.c (harness may build on
 * controllers; link/ may not, so link/_cwire.c reads its dicts through link/_attr.h).
 * Every function is static: each extension has its own copy. Include it after Python.h
 * and structmember.h.
 */
#ifndef FLYPEND_SLOTS_H
#define FLYPEND_SLOTS_H

/* A type whose instances a kernel reads and writes directly (as the generic attribute
   access does, without its type lookups): the generic getattro and setattro, and each name
   either a writable object slot (a __slots__ entry: read and written at its offset) or
   no data descriptor at all (in the instance __dict__); checked once per type and version
   (a change to the class, or to a base, checks again). One cache per role. Anything else
   takes the generic attribute access. */
#define MAX_NAMES 12
typedef struct {
    PyTypeObject *tp;
    unsigned int version;
    int plain, dict;           /* plain: as above; dict: some name lives in the __dict__ */
    Py_ssize_t off[MAX_NAMES]; /* > 0: the slot's offset; 0: the __dict__ */
} Plain;

/* an instance as a kernel reaches it: its names, and its dict and slots where plain */
typedef struct {
    PyObject *obj, *dict, **names[MAX_NAMES];
    const Py_ssize_t *off; /* NULL: the generic attribute access */
} Inst;

static int valid_version(PyTypeObject *tp) {
#ifdef Py_TPFLAGS_VALID_VERSION_TAG
    if (!PyType_HasFeature(tp, Py_TPFLAGS_VALID_VERSION_TAG))
        return 0;
#endif
    return tp->tp_version_tag != 0;
}

/* the offset of name's writable object slot in tp's instances, 0 for no data descriptor
   (the instance __dict__), -1 for anything else */
static Py_ssize_t slot_offset(PyTypeObject *tp, PyObject *name) {
    PyObject *d = _PyType_Lookup(tp, name); /* borrowed; never raises */
    if (d == NULL || Py_TYPE(d)->tp_descr_set == NULL)
        return 0;
    if (!Py_IS_TYPE(d, &PyMemberDescr_Type))
        return -1;
    PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
    if (m->type != T_OBJECT_EX || (m->flags & READONLY) || m->offset <= 0 ||
        !PyType_IsSubtype(tp, PyDescr_TYPE(d)) ||
        m->offset + (Py_ssize_t)sizeof(PyObject *) > tp->tp_basicsize)
        return -1;
    return m->offset;
}

/* obj as a kernel reaches it (in->dict a new reference, or NULL): directly where its
   type is plain for names (above), else through the generic attribute access */
static void reach(PyObject *obj, Plain *c, PyObject **names[], int n, Inst *in) {
    PyTypeObject *tp = Py_TYPE(obj);
    in->obj = obj;
    in->dict = NULL;
    in->off = NULL;
    memcpy(in->names, names, n * sizeof names[0]);
    if (!(tp == c->tp && valid_version(tp) && tp->tp_version_tag == c->version)) {
        int plain = tp->tp_getattro == PyObject_GenericGetAttr &&
                    tp->tp_setattro == PyObject_GenericSetAttr;
        c->dict = 0;
        for (int i = 0; plain && i < n; i++) {
            c->off[i] = slot_offset(tp, *names[i]);
            plain = c->off[i] >= 0;
            c->dict |= c->off[i] == 0;
        }
        c->tp = NULL;
        if (!valid_version(tp)) /* (a type without a version: checked each time) */
            return;
        c->tp = tp;
        c->version = tp->tp_version_tag;
        c->plain = plain;
    }
    if (!c->plain)
        return;
    if (c->dict) {
        in->dict = PyObject_GenericGetDict(obj, NULL);
        if (in->dict == NULL) {
            PyErr_Clear();
            return;
        }
    }
    in->off = c->off;
}

/* in's attribute i (a new reference) */
static PyObject *get(const Inst *in, int i) {
    PyObject *name = *in->names[i];
    if (in->off != NULL) {
        if (in->off[i] > 0) {
            PyObject *v = *(PyObject **)((char *)in->obj + in->off[i]);
            if (v != NULL)
                return Py_NewRef(v);
            PyErr_Format(PyExc_AttributeError, "'%.200s' object has no attribute '%U'",
                         Py_TYPE(in->obj)->tp_name, name);
            return NULL;
        }
        PyObject *v = PyDict_GetItemWithError(in->dict, name);
        if (v != NULL)
            return Py_NewRef(v);
        if (PyErr_Occurred())
            return NULL;
    }
    return PyObject_GetAttr(in->obj, name);
}

/* in's attribute i = v; -1 with an exception */
static int put(const Inst *in, int i, PyObject *v) {
    if (in->off == NULL)
        return PyObject_SetAttr(in->obj, *in->names[i], v);
    if (in->off[i] > 0) {
        PyObject **p = (PyObject **)((char *)in->obj + in->off[i]);
        PyObject *old = *p;
        *p = Py_NewRef(v);
        Py_XDECREF(old);
        return 0;
    }
    return PyDict_SetItem(in->dict, *in->names[i], v);
}

#endif
