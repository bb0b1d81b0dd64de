/* An attribute read of the C extensions through the instance __dict__ a caller checked
 * (no data descriptor of the type shadows the names it reads there): obj.name from the
 * dict, else the generic attribute access (a class attribute, a property).
 *
 * Included by link/_cwire.c and harness/core/_cplant.c (harness builds on link; the
 * function is static, each extension has its own copy). Include it after Python.h.
 */
#ifndef FLYPEND_ATTR_H
#define FLYPEND_ATTR_H

/* obj.name (a new reference), through dict where it is not NULL */
static PyObject *dict_attr(PyObject *obj, PyObject *dict, PyObject *name) {
    if (dict != NULL) {
        PyObject *v = PyDict_GetItemWithError(dict, name);
        if (v != NULL)
            return Py_NewRef(v);
        if (PyErr_Occurred())
            return NULL;
    }
    return PyObject_GetAttr(obj, name);
}

#endif
