/* The compiled build's way into the compiled plant: arm_plant.c's step as a function of a
 * CPython extension, built with the wheel (setup.py) from the same source and flags as the library
 * that sim_backend/native_build.py builds on first use for ctypes.
 *
 * Through ctypes a step costs about 1.4 us of which the C arithmetic is 0.2: packing the torque
 * into the struct, the foreign call, unpacking q, qdot and t. Here one call takes the plant's
 * address and the torque and returns (q, qdot, t), or arm_plant.c's error code as an int.
 * sim_backend/native_plant.py uses it only when the compiled tick path runs (railc_hil/compiled.py)
 * and checks the ABI and the struct's size against its ctypes mirror first.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "arm_plant.c"

static PyObject *floats(const double *x, Py_ssize_t n)
{
    PyObject *out = PyTuple_New(n);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t j = 0; j < n; j++) {
        PyObject *value = PyFloat_FromDouble(x[j]);
        if (value == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, j, value);
    }
    return out;
}

/* advance(address, tau) -> (q, qdot, t) | error code: the torque held over the step, the step
 * (dt and substeps as the struct holds them), the state it leaves. */
static PyObject *advance(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "advance(address, tau) takes two arguments");
        return NULL;
    }
    ArmPlant *plant = PyLong_AsVoidPtr(args[0]);
    if (plant == NULL) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "advance: a null plant");
        return NULL;
    }
    PyObject *tau = PySequence_Fast(args[1], "advance: tau must be a sequence");
    if (tau == NULL)
        return NULL;
    if (PySequence_Fast_GET_SIZE(tau) != N) {
        Py_DECREF(tau);
        PyErr_Format(PyExc_ValueError, "advance: tau needs %d values", N);
        return NULL;
    }
    PyObject **items = PySequence_Fast_ITEMS(tau);
    double torque[N];
    for (int j = 0; j < N; j++) {
        torque[j] = PyFloat_AsDouble(items[j]);
        if (torque[j] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(tau);
            return NULL;
        }
    }
    Py_DECREF(tau);
    for (int j = 0; j < N; j++)
        plant->state[STATE_TAU + j] = torque[j];
    int rc = arm_plant_advance(plant);
    if (rc)
        return PyLong_FromLong(rc);
    PyObject *q = floats(plant->state, N);
    PyObject *qdot = q == NULL ? NULL : floats(plant->state + N, N);
    PyObject *t = qdot == NULL ? NULL : PyFloat_FromDouble(plant->state[STATE_T]);
    if (t == NULL) {
        Py_XDECREF(q);
        Py_XDECREF(qdot);
        return NULL;
    }
    PyObject *out = PyTuple_Pack(3, q, qdot, t);
    Py_DECREF(q);
    Py_DECREF(qdot);
    Py_DECREF(t);
    return out;
}

static PyObject *layout(PyObject *module, PyObject *unused)
{
    (void)module;
    (void)unused;
    return Py_BuildValue("(iii)", ARM_PLANT_ABI, (int)sizeof(ArmPlant), STATE_LEN);
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL, "advance(address, tau) -> (q, qdot, t) | code"},
    {"layout", layout, METH_NOARGS, "(ABI, sizeof(ArmPlant), state length)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_arm_plant_step", "arm_plant.c's step for the compiled tick path", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__arm_plant_step(void) { return PyModule_Create(&module_def); }
