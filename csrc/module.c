/* flexarm._native: the Python bindings of the kernels (the limited API, abi3).
 *
 * Arrays come in as buffers: C-contiguous float64 of a checked shape, else a ValueError that
 * names the function and the argument (never a crash). Outputs are allocated by the Python
 * wrapper (flexarm._kernel) and passed in. Every loop runs with the GIL released. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdlib.h>
#include <string.h>
#include "flexarm.h"
#include "model.h"

#ifndef FLEXARM_SOURCE_HASH
#error "FLEXARM_SOURCE_HASH (the hash of csrc/, setup.py defines it) is not defined"
#endif

#define ANY (-1)
#define MAX_BUFFERS 24

/* the buffers one call holds, released together */
typedef struct {
    Py_buffer v[MAX_BUFFERS];
    int n;
} buffers;

static void release(buffers *b)
{
    for (int i = 0; i < b->n; i++)
        PyBuffer_Release(&b->v[i]);
    b->n = 0;
}

static int is_float64(const Py_buffer *v)
{
    const char *f = v->format;
    if (f == NULL || v->itemsize != 8)
        return 0;
    if (f[0] == '<' || f[0] == '=' || f[0] == '@')
        f++;
    return f[0] == 'd' && f[1] == '\0';
}

/* The data of the array o, held in b: C-contiguous float64, ndim dimensions, shape[d] as given
 * (ANY: any extent, then filled in), writable if asked. NULL with a ValueError otherwise;
 * what says the expected shape for the message, e.g. "(n, 2)". */
static double *array(buffers *b, PyObject *o, const char *fn, const char *name, int writable, int ndim,
                     Py_ssize_t *shape, const char *what)
{
    Py_buffer *v = &b->v[b->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (b->n >= MAX_BUFFERS) {
        PyErr_Format(PyExc_RuntimeError, "%s: too many arrays", fn);
        return NULL;
    }
    if (PyObject_GetBuffer(o, v, flags) != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: %s must be a C-contiguous%s float64 array of shape %s, got %R", fn, name,
                     writable ? ", writable" : "", what, (PyObject *)Py_TYPE(o));
        return NULL;
    }
    b->n++;
    int ok = is_float64(v) && v->ndim == ndim;
    for (int d = 0; ok && d < ndim; d++) {
        if (shape[d] == ANY)
            shape[d] = v->shape[d];
        else if (v->shape[d] != shape[d])
            ok = 0;
    }
    if (!ok) {
        PyObject *got = PyTuple_New(v->ndim);
        for (int d = 0; got && d < v->ndim; d++)
            PyTuple_SetItem(got, d, PyLong_FromSsize_t(v->shape[d]));
        PyErr_Format(PyExc_ValueError, "%s: %s must be a float64 array of shape %s, got format %s and shape %R", fn,
                     name, what, v->format ? v->format : "?", got ? got : Py_None);
        Py_XDECREF(got);
        return NULL;
    }
    return (double *)v->buf;
}

#define SHAPE(...) ((Py_ssize_t[]){__VA_ARGS__})

/* the packed robot (N_ROBOT, 2) and effects (N_EFFECTS,) */
static int packed(buffers *b, const char *fn, PyObject *po, PyObject *eo, double **p, double **e)
{
    *p = NULL;
    if (e)
        *e = NULL;
    *p = array(b, po, fn, "p (the packed robot)", 0, 2, SHAPE(N_ROBOT, 2), "(N_ROBOT, 2)");
    if (!*p)
        return 0;
    if (eo) {
        *e = array(b, eo, fn, "e (the packed effects)", 0, 1, SHAPE(N_EFFECTS), "(N_EFFECTS,)");
        if (!*e)
            return 0;
    }
    return 1;
}

static int positive(const char *fn, const char *name, Py_ssize_t v)
{
    if (v > 0)
        return 1;
    PyErr_Format(PyExc_ValueError, "%s: %s must be positive, got %zd", fn, name, v);
    return 0;
}

#define FAIL                                                                                                          \
    do {                                                                                                              \
        release(&b);                                                                                                  \
        return NULL;                                                                                                  \
    } while (0)
#define NEED(ptr)                                                                                                     \
    if (!(ptr))                                                                                                       \
    FAIL

/* -- the plant ------------------------------------------------------------------------------------- */

static PyObject *py_rhs(PyObject *self, PyObject *args)
{
    static const char fn[] = "rhs";
    PyObject *xo, *to, *po, *eo, *oo;
    double t, *p, *e, trig[N_ANGLES];
    int force;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOdpOOO:rhs", &xo, &to, &t, &force, &po, &eo, &oo))
        return NULL;
    double *x = array(&b, xo, fn, "x", 0, 1, SHAPE(8), "(8,)");
    NEED(x);
    double *tau = array(&b, to, fn, "tau_m", 0, 1, SHAPE(2), "(2,)");
    NEED(tau);
    NEED(packed(&b, fn, po, eo, &p, &e));
    double *out = array(&b, oo, fn, "out", 1, 1, SHAPE(8), "(8,)");
    NEED(out);
    fl_angles(x, p, e, trig);
    fl_rhs(x, trig, tau[0], tau[1], fl_chirp_sine(t, e), force, p, e, out);
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_rk4_interval(PyObject *self, PyObject *args)
{
    static const char fn[] = "rk4_interval";
    PyObject *xo, *to, *po, *eo;
    double t0, ts, *p, *e;
    Py_ssize_t n_sub;
    int refined;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOddnOO:rk4_interval", &xo, &to, &t0, &ts, &n_sub, &po, &eo))
        return NULL;
    double *x = array(&b, xo, fn, "x", 1, 1, SHAPE(8), "(8,)");
    NEED(x);
    double *tau = array(&b, to, fn, "tau_m", 0, 1, SHAPE(2), "(2,)");
    NEED(tau);
    NEED(packed(&b, fn, po, eo, &p, &e));
    NEED(positive(fn, "n_sub", n_sub));
    Py_BEGIN_ALLOW_THREADS
    refined = fl_rk4_interval(x, tau, t0, ts, n_sub, p, e);
    Py_END_ALLOW_THREADS
    release(&b);
    return PyBool_FromLong(refined);
}

static PyObject *py_observe(PyObject *self, PyObject *args)
{
    static const char fn[] = "observe";
    PyObject *xo, *no, *po, *eo, *oo;
    Py_ssize_t k;
    double *p, *e;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OnOOOO:observe", &xo, &k, &no, &po, &eo, &oo))
        return NULL;
    double *x = array(&b, xo, fn, "x", 0, 1, SHAPE(8), "(8,)");
    NEED(x);
    Py_ssize_t *ns = SHAPE(ANY, 2);
    double *noise = array(&b, no, fn, "qm_noise", 0, 2, ns, "(n, 2)");
    NEED(noise);
    NEED(packed(&b, fn, po, eo, &p, &e));
    double *out = array(&b, oo, fn, "out", 1, 3, SHAPE(N_OUT, ns[0], 2), "(N_OUT, n, 2), n as qm_noise's");
    NEED(out);
    if (k < 0 || k >= ns[0]) {
        PyErr_Format(PyExc_ValueError, "%s: k = %zd is not a sample of the %zd", fn, k, ns[0]);
        FAIL;
    }
    int status = fl_observe(x, k, noise, 2, p, e, out, ns[0]);
    release(&b);
    return PyLong_FromLong(status);
}

static PyObject *py_plant_sample(PyObject *self, PyObject *args)
{
    static const char fn[] = "plant_sample";
    PyObject *xo, *to, *po, *eo, *oo;
    Py_ssize_t k, n_sub;
    double ts, *p, *e;
    int refined;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOndnOOO:plant_sample", &xo, &to, &k, &ts, &n_sub, &po, &eo, &oo))
        return NULL;
    double *x = array(&b, xo, fn, "x", 1, 1, SHAPE(8), "(8,)");
    NEED(x);
    double *tau = array(&b, to, fn, "tau_m", 0, 1, SHAPE(2), "(2,)");
    NEED(tau);
    NEED(packed(&b, fn, po, eo, &p, &e));
    Py_ssize_t *os = SHAPE(N_OUT, ANY, 2);
    double *out = array(&b, oo, fn, "out", 1, 3, os, "(N_OUT, n, 2)");
    NEED(out);
    NEED(positive(fn, "n_sub", n_sub));
    if (k < 0 || k >= os[1]) {
        PyErr_Format(PyExc_ValueError, "%s: k = %zd is not a sample of the %zd", fn, k, os[1]);
        FAIL;
    }
    Py_BEGIN_ALLOW_THREADS
    refined = fl_plant_sample(x, tau[0], tau[1], k, ts, n_sub, p, e, out, os[1]);
    Py_END_ALLOW_THREADS
    release(&b);
    return PyBool_FromLong(refined);
}

static PyObject *py_closed_loop(PyObject *self, PyObject *args)
{
    static const char fn[] = "closed_loop";
    PyObject *po, *eo, *ro, *fo, *no, *x0o, *oo, *xo;
    double ts, *p, *e;
    Py_ssize_t n_sub;
    int64_t status, k_fail, refined;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOdnOO:closed_loop", &po, &eo, &ro, &fo, &no, &x0o, &ts, &n_sub, &oo, &xo))
        return NULL;
    NEED(packed(&b, fn, po, eo, &p, &e));
    Py_ssize_t *rs = SHAPE(ANY, 2);
    double *qm_ref = array(&b, ro, fn, "qm_ref", 0, 2, rs, "(n, 2)");
    NEED(qm_ref);
    Py_ssize_t n = rs[0];
    double *tau_ffw = array(&b, fo, fn, "tau_ffw", 0, 2, SHAPE(n, 2), "(n, 2), n as qm_ref's");
    NEED(tau_ffw);
    double *noise = array(&b, no, fn, "qm_noise", 0, 2, SHAPE(n, 2), "(n, 2), n as qm_ref's");
    NEED(noise);
    double *x0 = array(&b, x0o, fn, "x0", 0, 1, SHAPE(8), "(8,)");
    NEED(x0);
    double *out = array(&b, oo, fn, "out", 1, 3, SHAPE(N_OUT, n, 2), "(N_OUT, n, 2), n as qm_ref's");
    NEED(out);
    double *x = array(&b, xo, fn, "x", 1, 1, SHAPE(8), "(8,)");
    NEED(x);
    NEED(positive(fn, "n_sub", n_sub));
    Py_BEGIN_ALLOW_THREADS
    fl_closed_loop(p, e, qm_ref, tau_ffw, noise, x0, ts, n_sub, n, out, &status, &k_fail, x, &refined);
    Py_END_ALLOW_THREADS
    release(&b);
    return Py_BuildValue("LLL", (long long)status, (long long)k_fail, (long long)refined);
}

/* -- the plant for a controller outside the kernel: an iterator of statuses ------------------------ */

typedef struct {
    PyObject_HEAD
    buffers b;
    double *x, *tau_m, *p, *e, *s, *noise, *out, *meas;
    double xt[8], ts;
    int64_t n_sub, n, k;
    int started, done;
} PlantObject;

static void plant_dealloc(PyObject *self)
{
    PyTypeObject *tp = Py_TYPE(self);
    release(&((PlantObject *)self)->b);
    freefunc tp_free = (freefunc)PyType_GetSlot(tp, Py_tp_free);
    tp_free(self);
    Py_DECREF(tp);
}

/* The first call measures sample 0; each further one holds the torques the caller has written
 * into tau_m over sample k (fl_plant_sample) and measures sample k + 1; after the last sample's
 * torques, OK; then the iteration ends (also after a status other than OK). */
static PyObject *plant_next(PyObject *self)
{
    PlantObject *q = (PlantObject *)self;
    int status = OK;
    if (q->done)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    if (q->started) {
        fl_plant_sample(q->xt, q->tau_m[0], q->tau_m[1], q->k, q->ts, q->n_sub, q->p, q->e, q->out, q->n);
        memcpy(q->x, q->xt, sizeof q->xt);
        q->k++;
    }
    q->started = 1;
    if (q->k < q->n) {
        status = fl_measure(q->xt, q->k, q->ts, q->noise, q->p, q->e, q->s, q->out, q->n, q->meas);
        if (status != OK)
            q->done = 1;
    } else {
        q->done = 1;
    }
    Py_END_ALLOW_THREADS
    return PyLong_FromLong(status);
}

static PyType_Slot plant_slots[] = {
    {Py_tp_doc, "The plant sample by sample for a controller outside the kernel (flexarm._kernel.plant)."},
    {Py_tp_dealloc, plant_dealloc},
    {Py_tp_iter, PyObject_SelfIter},
    {Py_tp_iternext, plant_next},
    {0, NULL},
};

static PyType_Spec plant_spec = {
    .name = "flexarm._native.Plant",
    .basicsize = sizeof(PlantObject),
    .flags = Py_TPFLAGS_DEFAULT,
    .slots = plant_slots,
};

static PyObject *py_plant(PyObject *module, PyObject *args)
{
    static const char fn[] = "plant";
    PyObject *xo, *to, *po, *eo, *so, *no, *oo, *mo;
    double ts;
    Py_ssize_t n_sub;
    PyTypeObject *tp = (PyTypeObject *)PyObject_GetAttrString(module, "Plant");
    if (!tp)
        return NULL;
    if (!PyArg_ParseTuple(args, "OOdnOOOOOO:plant", &xo, &to, &ts, &n_sub, &po, &eo, &so, &no, &oo, &mo)) {
        Py_DECREF(tp);
        return NULL;
    }
    allocfunc alloc = (allocfunc)PyType_GetSlot(tp, Py_tp_alloc);
    PlantObject *q = (PlantObject *)alloc(tp, 0);
    Py_DECREF(tp);
    if (!q)
        return NULL;
    q->b.n = 0;
    buffers *b = &q->b;
    q->ts = ts;
    q->n_sub = n_sub;
    q->k = 0;
    q->started = q->done = 0;
    if (!(q->x = array(b, xo, fn, "x", 1, 1, SHAPE(8), "(8,)")))
        goto fail;
    if (!(q->tau_m = array(b, to, fn, "tau_m", 0, 1, SHAPE(2), "(2,)")))
        goto fail;
    if (!packed(b, fn, po, eo, &q->p, &q->e))
        goto fail;
    if (!(q->s = array(b, so, fn, "s (the packed sensor)", 0, 1, SHAPE(N_SENSOR), "(N_SENSOR,)")))
        goto fail;
    Py_ssize_t *ns = SHAPE(ANY, N_NOISE);
    if (!(q->noise = array(b, no, fn, "noise", 0, 2, ns, "(n, 6)")))
        goto fail;
    q->n = ns[0];
    if (!(q->out = array(b, oo, fn, "out", 1, 3, SHAPE(N_OUT, q->n, 2), "(N_OUT, n, 2), n as noise's")))
        goto fail;
    if (!(q->meas = array(b, mo, fn, "meas", 1, 2, SHAPE(q->n, N_MEAS), "(n, 4), n as noise's")))
        goto fail;
    if (!positive(fn, "n_sub", n_sub))
        goto fail;
    memcpy(q->xt, q->x, sizeof q->xt);
    return (PyObject *)q;
fail:
    Py_DECREF(q);
    return NULL;
}

/* -- the sensor ------------------------------------------------------------------------------------ */

static PyObject *py_sensor_record(PyObject *self, PyObject *args)
{
    static const char fn[] = "sensor_record";
    PyObject *qo, *wo, *ao, *po, *so, *to, *co, *mo;
    double *p;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOO:sensor_record", &qo, &wo, &ao, &po, &so, &to, &co, &mo))
        return NULL;
    Py_ssize_t *qs = SHAPE(ANY, 2);
    double *qa = array(&b, qo, fn, "qa", 0, 2, qs, "(n, 2)");
    NEED(qa);
    Py_ssize_t n = qs[0];
    double *qa_dot = array(&b, wo, fn, "qa_dot", 0, 2, SHAPE(n, 2), "(n, 2), n as qa's");
    NEED(qa_dot);
    double *qa_ddot = array(&b, ao, fn, "qa_ddot", 0, 2, SHAPE(n, 2), "(n, 2), n as qa's");
    NEED(qa_ddot);
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *s = array(&b, so, fn, "s (the packed sensor)", 0, 1, SHAPE(N_SENSOR), "(N_SENSOR,)");
    NEED(s);
    double *tcp = array(&b, to, fn, "tcp", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(tcp);
    double *acc = array(&b, co, fn, "acc", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(acc);
    double *acc_mount = array(&b, mo, fn, "acc_mount", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(acc_mount);
    Py_BEGIN_ALLOW_THREADS
    fl_sensor_record(qa, qa_dot, qa_ddot, n, p, s, tcp, acc, acc_mount);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* -- the preparation ------------------------------------------------------------------------------- */

static PyObject *py_deflection_ode(PyObject *self, PyObject *args)
{
    static const char fn[] = "deflection_ode";
    PyObject *to, *do_, *po, *oo;
    double ts, *p;
    Py_ssize_t n_sub;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOdnO:deflection_ode", &to, &do_, &po, &ts, &n_sub, &oo))
        return NULL;
    Py_ssize_t *ts_ = SHAPE(ANY, 2);
    double *tau = array(&b, to, fn, "tau", 0, 2, ts_, "(n, 2)");
    NEED(tau);
    Py_ssize_t n = ts_[0];
    double *tau_dot = array(&b, do_, fn, "tau_dot", 0, 2, SHAPE(n, 2), "(n, 2), n as tau's");
    NEED(tau_dot);
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *out = array(&b, oo, fn, "out", 1, 3, SHAPE(3, n, 2), "(3, n, 2), n as tau's");
    NEED(out);
    NEED(positive(fn, "n_sub", n_sub));
    NEED(positive(fn, "the number of samples", n));
    double *work = malloc(FL_DEFLECTION_WORK(n_sub) * sizeof(double));
    if (!work) {
        PyErr_NoMemory();
        FAIL;
    }
    Py_BEGIN_ALLOW_THREADS
    fl_deflection_ode(tau, tau_dot, n, p, ts, n_sub, out, work);
    Py_END_ALLOW_THREADS
    free(work);
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_inverse_kinematics_taylor(PyObject *self, PyObject *args)
{
    static const char fn[] = "inverse_kinematics_taylor";
    PyObject *Po, *qo;
    double l1, l2, sign, min_manipulability;
    int64_t unreachable, singular;
    int wraps;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OddddO:inverse_kinematics_taylor", &Po, &l1, &l2, &sign, &min_manipulability, &qo))
        return NULL;
    Py_ssize_t *ps = SHAPE(ANY, 2, ANY);
    double *P = array(&b, Po, fn, "P", 0, 3, ps, "(n, 2, K + 1)");
    NEED(P);
    double *qa = array(&b, qo, fn, "qa", 1, 3, SHAPE(ps[0], 2, ps[2]), "(n, 2, K + 1), as P's");
    NEED(qa);
    NEED(positive(fn, "K + 1", ps[2]));
    Py_BEGIN_ALLOW_THREADS
    fl_inverse_kinematics_taylor(P, ps[0], ps[2] - 1, l1, l2, sign, min_manipulability, qa, &unreachable, &singular,
                                 &wraps);
    Py_END_ALLOW_THREADS
    release(&b);
    return Py_BuildValue("LLN", (long long)unreachable, (long long)singular, PyBool_FromLong(wraps));
}

static PyObject *py_motor_reference(PyObject *self, PyObject *args)
{
    static const char fn[] = "motor_reference";
    PyObject *qo, *do_, *to, *po, *ro, *vo, *fo;
    double *p;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOO:motor_reference", &qo, &do_, &to, &po, &ro, &vo, &fo))
        return NULL;
    Py_ssize_t *ts_ = SHAPE(ANY, 2);
    double *tau_arm = array(&b, to, fn, "tau_arm", 0, 2, ts_, "(n, 2)");
    NEED(tau_arm);
    Py_ssize_t n = ts_[0];
    Py_ssize_t *qs = SHAPE(ANY, n, 2);
    double *qa = array(&b, qo, fn, "qa", 0, 3, qs, "(K + 1, n, 2), K >= 2, n as tau_arm's");
    NEED(qa);
    if (qs[0] < 3) {
        PyErr_Format(PyExc_ValueError, "%s: qa must hold at least 3 derivatives, got %zd", fn, qs[0]);
        FAIL;
    }
    double *dq = array(&b, do_, fn, "dq", 0, 3, SHAPE(3, n, 2), "(3, n, 2), n as tau_arm's");
    NEED(dq);
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *qm_ref = array(&b, ro, fn, "qm_ref", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(qm_ref);
    double *qm_ref_dot = array(&b, vo, fn, "qm_ref_dot", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(qm_ref_dot);
    double *tau_ffw = array(&b, fo, fn, "tau_ffw", 1, 2, SHAPE(n, 2), "(n, 2)");
    NEED(tau_ffw);
    Py_BEGIN_ALLOW_THREADS
    fl_motor_reference(qa, dq, tau_arm, n, p, qm_ref, qm_ref_dot, tau_ffw);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_arm_torque_derivatives(PyObject *self, PyObject *args)
{
    static const char fn[] = "arm_torque_derivatives";
    PyObject *qo, *po, *oo;
    double *p;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOO:arm_torque_derivatives", &qo, &po, &oo))
        return NULL;
    Py_ssize_t *qs = SHAPE(ANY, ANY, 2);
    double *qa = array(&b, qo, fn, "qa", 0, 3, qs, "(>= 5, n, 2)");
    NEED(qa);
    if (qs[0] < 5) {
        PyErr_Format(PyExc_ValueError, "%s: qa must hold at least 5 derivatives, got %zd", fn, qs[0]);
        FAIL;
    }
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *out = array(&b, oo, fn, "out", 1, 3, SHAPE(3, qs[1], 2), "(3, n, 2), n as qa's");
    NEED(out);
    Py_BEGIN_ALLOW_THREADS
    fl_arm_torque_derivatives(qa, qs[1], p, out);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_time_law(PyObject *self, PyObject *args)
{
    static const char fn[] = "time_law";
    PyObject *to, *lo, *dpo, *oo;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOO:time_law", &to, &lo, &dpo, &oo))
        return NULL;
    Py_ssize_t *ts_ = SHAPE(ANY);
    double *tau = array(&b, to, fn, "tau", 0, 1, ts_, "(n,)");
    NEED(tau);
    Py_ssize_t *ls = SHAPE(FL_LAW_ORDER + 1, ANY);
    double *law = array(&b, lo, fn, "law", 0, 2, ls, "(5, degree + 1)");
    NEED(law);
    double *dp = array(&b, dpo, fn, "duration_powers", 0, 1, SHAPE(FL_LAW_ORDER + 1), "(5,)");
    NEED(dp);
    double *out = array(&b, oo, fn, "out", 1, 2, SHAPE(FL_LAW_ORDER + 1, ts_[0]), "(5, n), n as tau's");
    NEED(out);
    Py_BEGIN_ALLOW_THREADS
    fl_time_law(tau, ts_[0], law, ls[1], dp, out);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_line_coefficients(PyObject *self, PyObject *args)
{
    static const char fn[] = "line_coefficients";
    PyObject *to, *ao, *bo, *lo, *dpo, *fo, *oo;
    double t0, duration;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OddOOOOOO:line_coefficients", &to, &t0, &duration, &ao, &bo, &lo, &dpo, &fo, &oo))
        return NULL;
    Py_ssize_t *ts_ = SHAPE(ANY);
    double *t = array(&b, to, fn, "t", 0, 1, ts_, "(n,)");
    NEED(t);
    double *a = array(&b, ao, fn, "a", 0, 1, SHAPE(2), "(2,)");
    NEED(a);
    double *bb = array(&b, bo, fn, "b", 0, 1, SHAPE(2), "(2,)");
    NEED(bb);
    Py_ssize_t *ls = SHAPE(FL_LAW_ORDER + 1, ANY);
    double *law = array(&b, lo, fn, "law", 0, 2, ls, "(5, degree + 1)");
    NEED(law);
    double *dp = array(&b, dpo, fn, "duration_powers", 0, 1, SHAPE(FL_LAW_ORDER + 1), "(5,)");
    NEED(dp);
    double *inv_f = array(&b, fo, fn, "inv_factorial", 0, 1, SHAPE(FL_LAW_ORDER + 1), "(5,)");
    NEED(inv_f);
    double *out = array(&b, oo, fn, "out", 1, 3, SHAPE(ts_[0], 2, FL_LAW_ORDER + 1), "(n, 2, 5), n as t's");
    NEED(out);
    Py_BEGIN_ALLOW_THREADS
    fl_line_coefficients(t, ts_[0], t0, duration, a, bb, law, ls[1], dp, inv_f, out);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_jet_derivatives(PyObject *self, PyObject *args)
{
    static const char fn[] = "jet_derivatives";
    PyObject *co, *fo, *oo;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOO:jet_derivatives", &co, &fo, &oo))
        return NULL;
    Py_ssize_t *cs = SHAPE(ANY, ANY);
    double *c = array(&b, co, fn, "c", 0, 2, cs, "(m, K + 1)");
    NEED(c);
    double *f = array(&b, fo, fn, "factorials", 0, 1, SHAPE(cs[1]), "(K + 1,)");
    NEED(f);
    double *out = array(&b, oo, fn, "out", 1, 2, SHAPE(cs[1], cs[0]), "(K + 1, m)");
    NEED(out);
    Py_BEGIN_ALLOW_THREADS
    fl_jet_derivatives(c, cs[0], cs[1], f, out);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_jet_sin_cos(PyObject *self, PyObject *args)
{
    static const char fn[] = "jet_sin_cos";
    PyObject *uo, *so, *co;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOO:jet_sin_cos", &uo, &so, &co))
        return NULL;
    Py_ssize_t *us = SHAPE(ANY, ANY);
    double *u = array(&b, uo, fn, "u", 0, 2, us, "(m, K + 1)");
    NEED(u);
    double *s = array(&b, so, fn, "s", 1, 2, SHAPE(us[0], us[1]), "(m, K + 1), as u's");
    NEED(s);
    double *c = array(&b, co, fn, "c", 1, 2, SHAPE(us[0], us[1]), "(m, K + 1), as u's");
    NEED(c);
    if (us[1] > 0) {
        Py_BEGIN_ALLOW_THREADS
        fl_jet_sin_cos(u, us[0], us[1], s, c);
        Py_END_ALLOW_THREADS
    }
    release(&b);
    Py_RETURN_NONE;
}

/* -- the estimators' passes ------------------------------------------------------------------------ */

static int block(const char *fn, const char *name, Py_ssize_t start, Py_ssize_t size, Py_ssize_t nx)
{
    if (start < 0 || start + size <= nx)
        return 1;
    PyErr_Format(PyExc_ValueError, "%s: %s = %zd leaves no room for its %zd states in %zd", fn, name, start, size, nx);
    return 0;
}

static PyObject *py_filter_pass(PyObject *self, PyObject *args)
{
    static const char fn[] = "filter_pass";
    PyObject *po, *eo, *so, *qo, *ao, *to, *x0o, *p0o, *jwo, *o[7];
    Py_ssize_t n_sub, idm, ib, im, ir;
    int store, status;
    double *p, *e, logdet;
    int64_t k_fail;
    fl_filter_args q;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOOdnnnnnpOOOOOOOO:filter_pass", &po, &eo, &so, &qo, &ao, &to, &x0o, &p0o,
                          &q.ts, &n_sub, &idm, &ib, &im, &ir, &store, &jwo, &o[0], &o[1], &o[2], &o[3], &o[4],
                          &o[5], &o[6]))
        return NULL;
    NEED(packed(&b, fn, po, eo, &p, &e));
    q.p = p, q.e = e;
    NEED(q.settings = array(&b, so, fn, "settings", 0, 1, SHAPE(N_EKF), "(N_EKF,)"));
    Py_ssize_t *qs = SHAPE(ANY, 2);
    NEED(q.qm_meas = array(&b, qo, fn, "qm_meas", 0, 2, qs, "(n, 2)"));
    Py_ssize_t n = qs[0];
    NEED(q.acc_meas = array(&b, ao, fn, "acc_meas", 0, 2, SHAPE(n, 2), "(n, 2), n as qm_meas's"));
    NEED(q.tau_m = array(&b, to, fn, "tau_m", 0, 2, SHAPE(n, 2), "(n, 2), n as qm_meas's"));
    Py_ssize_t *xs_ = SHAPE(ANY);
    NEED(q.x0 = array(&b, x0o, fn, "x0", 0, 1, xs_, "(nx,)"));
    Py_ssize_t nx = xs_[0], nd = idm >= 0 ? 10 : 8, ns = store ? n : 1;
    NEED(q.p0 = array(&b, p0o, fn, "p0", 0, 1, SHAPE(nx), "(nx,), nx as x0's"));
    Py_ssize_t *js = SHAPE(n, 4, ANY);
    NEED(q.jw = array(&b, jwo, fn, "jw", 0, 3, js, "(n, 4, p), n as qm_meas's"));
    Py_ssize_t npar = js[2];
    NEED(q.xs = array(&b, o[0], fn, "xs", 1, 2, SHAPE(n, nx), "(n, nx)"));
    NEED(q.xps = array(&b, o[1], fn, "xps", 1, 2, SHAPE(n, nx), "(n, nx)"));
    NEED(q.Ps = array(&b, o[2], fn, "Ps", 1, 3, SHAPE(ns, nx, nx), "(n or 1, nx, nx)"));
    NEED(q.Pps = array(&b, o[3], fn, "Pps", 1, 3, SHAPE(ns, nx, nx), "(n or 1, nx, nx)"));
    NEED(q.Phis = array(&b, o[4], fn, "Phis", 1, 3, SHAPE(ns, nd, nd), "(n or 1, nd, nd)"));
    NEED(q.white = array(&b, o[5], fn, "white", 1, 2, SHAPE(n, 4), "(n, 4)"));
    NEED(q.score_cov = array(&b, o[6], fn, "score_cov", 1, 2, SHAPE(npar, npar), "(p, p), p as jw's"));
    NEED(positive(fn, "n_sub", n_sub));
    NEED(positive(fn, "the number of samples", n));
    if (nx < nd) {
        PyErr_Format(PyExc_ValueError, "%s: x0 must hold at least the %zd dynamic states, got %zd", fn, nd, nx);
        FAIL;
    }
    NEED(block(fn, "idm", idm, 2, nx) && block(fn, "ib", ib, 2, nx) && block(fn, "im", im, 3, nx)
         && block(fn, "ir", ir, 8, nx));
    q.n_sub = n_sub, q.idm = idm, q.ib = ib, q.im = im, q.ir = ir, q.n = n, q.nx = nx, q.npar = npar;
    q.store = store;
    Py_BEGIN_ALLOW_THREADS
    status = fl_filter_pass(&q, &logdet, &k_fail);
    Py_END_ALLOW_THREADS
    release(&b);
    if (status != 0)
        return PyErr_NoMemory();
    return Py_BuildValue("dL", logdet, (long long)k_fail);
}

static PyObject *py_rts_pass(PyObject *self, PyObject *args)
{
    static const char fn[] = "rts_pass";
    PyObject *xo, *xpo, *Po, *Ppo, *Pho, *xmo, *Pmo;
    int64_t k_fail;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOO:rts_pass", &xo, &xpo, &Po, &Ppo, &Pho, &xmo, &Pmo))
        return NULL;
    Py_ssize_t *xs_ = SHAPE(ANY, ANY);
    double *xs = array(&b, xo, fn, "xs", 0, 2, xs_, "(n, nx)");
    NEED(xs);
    Py_ssize_t n = xs_[0], nx = xs_[1];
    double *xps = array(&b, xpo, fn, "xps", 0, 2, SHAPE(n, nx), "(n, nx), as xs's");
    NEED(xps);
    double *Ps = array(&b, Po, fn, "Ps", 0, 3, SHAPE(n, nx, nx), "(n, nx, nx), n, nx as xs's");
    NEED(Ps);
    double *Pps = array(&b, Ppo, fn, "Pps", 0, 3, SHAPE(n, nx, nx), "(n, nx, nx), n, nx as xs's");
    NEED(Pps);
    Py_ssize_t *phs = SHAPE(n, ANY, ANY);
    double *Phis = array(&b, Pho, fn, "Phis", 0, 3, phs, "(n, nd, nd), n as xs's");
    NEED(Phis);
    if (phs[1] != phs[2] || phs[1] > nx) {
        PyErr_Format(PyExc_ValueError, "%s: Phis must be (n, nd, nd) with nd <= %zd", fn, nx);
        FAIL;
    }
    double *xm = array(&b, xmo, fn, "xm", 1, 2, SHAPE(n, nx), "(n, nx)");
    NEED(xm);
    double *Pm = array(&b, Pmo, fn, "Pm", 1, 3, SHAPE(n, nx, nx), "(n, nx, nx)");
    NEED(Pm);
    Py_BEGIN_ALLOW_THREADS
    k_fail = fl_rts_pass(xs, xps, Ps, Pps, Phis, n, nx, phs[1], xm, Pm);
    Py_END_ALLOW_THREADS
    release(&b);
    if (k_fail < 0)
        return PyErr_NoMemory();
    return PyLong_FromLongLong(k_fail);
}

/* -- test entry points: the model's terms one by one, for the tests (not used by flexarm) ------ */

static PyObject *py_test_terms(PyObject *self, PyObject *args)
{
    static const char fn[] = "_test_terms";
    PyObject *po, *eo;
    double x, s1, c1, tau_m, *p, *e;
    int i;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOidddd:_test_terms", &po, &eo, &i, &x, &s1, &c1, &tau_m))
        return NULL;
    NEED(packed(&b, fn, po, eo, &p, &e));
    if (i < 0 || i > 1) {
        PyErr_Format(PyExc_ValueError, "%s: joint %d is not 0 or 1", fn, i);
        FAIL;
    }
    PyObject *r = Py_BuildValue("{s:d,s:d,s:d,s:d}", "spring", fl_spring(x, p, i), "friction", fl_friction(x, p, i),
                                "ripple_torque", fl_ripple_torque(x, s1, c1, tau_m, e), "resolver_error",
                                fl_resolver_error(x, e));
    release(&b);
    return r;
}

static PyObject *py_test_pid(PyObject *self, PyObject *args)
{
    static const char fn[] = "_test_pid";
    PyObject *so;
    Py_ssize_t k;
    double err, tau_ffw, ts, kp, ki, kd;
    int i;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "nddddddOi:_test_pid", &k, &err, &tau_ffw, &ts, &kp, &ki, &kd, &so, &i))
        return NULL;
    double *state = array(&b, so, fn, "state", 1, 2, SHAPE(2, 2), "(2, 2)");
    NEED(state);
    if (i < 0 || i > 1) {
        PyErr_Format(PyExc_ValueError, "%s: joint %d is not 0 or 1", fn, i);
        FAIL;
    }
    double tau = fl_pid(k, err, tau_ffw, ts, kp, ki, kd, state, i);
    release(&b);
    return PyFloat_FromDouble(tau);
}

static PyObject *py_test_rotated(PyObject *self, PyObject *args)
{
    double s, c, d, so, co;
    if (!PyArg_ParseTuple(args, "ddd:_test_rotated", &s, &c, &d))
        return NULL;
    fl_rotated(s, c, d, &so, &co);
    return Py_BuildValue("dd", so, co);
}

static PyObject *angles_tuple(const double *a)
{
    PyObject *t = PyTuple_New(N_ANGLES);
    for (int j = 0; t && j < N_ANGLES; j++)
        PyTuple_SetItem(t, j, PyFloat_FromDouble(a[j]));
    return t;
}

static PyObject *py_test_angles(PyObject *self, PyObject *args)
{
    static const char fn[] = "_test_angles";
    PyObject *xo, *ao, *po, *eo;
    double *p, *e, a[N_ANGLES];
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOO:_test_angles", &xo, &ao, &po, &eo))
        return NULL;
    double *x = array(&b, xo, fn, "x", 0, 1, SHAPE(8), "(8,)");
    NEED(x);
    NEED(packed(&b, fn, po, eo, &p, &e));
    if (ao == Py_None) {
        fl_angles(x, p, e, a);
    } else {
        double *a0 = array(&b, ao, fn, "a0", 0, 1, SHAPE(N_ANGLES), "(12,)");
        NEED(a0);
        fl_angles_near(x, a0, p, e, a);
    }
    release(&b);
    return angles_tuple(a);
}

static PyObject *py_test_specific_force(PyObject *self, PyObject *args)
{
    static const char fn[] = "_test_specific_force";
    PyObject *xo, *po, *so;
    double a1, a2, *p, ax, az;
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OddOO:_test_specific_force", &xo, &a1, &a2, &po, &so))
        return NULL;
    double *x = array(&b, xo, fn, "x", 0, 1, SHAPE(8), "(8,)");
    NEED(x);
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *s = array(&b, so, fn, "s (the packed sensor)", 0, 1, SHAPE(N_SENSOR), "(N_SENSOR,)");
    NEED(s);
    fl_specific_force(x, a1, a2, p, s, &ax, &az);
    release(&b);
    return Py_BuildValue("dd", ax, az);
}

static PyObject *py_test_filter_model(PyObject *self, PyObject *args)
{
    static const char fn[] = "_test_filter_model";
    PyObject *xo, *ko, *po, *so;
    Py_ssize_t ib, im, ir;
    double *p, acc[2], sensor[N_SENSOR];
    buffers b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOnnnOO:_test_filter_model", &xo, &ko, &ib, &im, &ir, &po, &so))
        return NULL;
    Py_ssize_t *xs_ = SHAPE(ANY);
    double *x = array(&b, xo, fn, "x", 0, 1, xs_, "(nx,)");
    NEED(x);
    double *kin = array(&b, ko, fn, "kin", 0, 1, SHAPE(6), "(6,)");
    NEED(kin);
    NEED(packed(&b, fn, po, NULL, &p, NULL));
    double *s = array(&b, so, fn, "s (the packed sensor)", 0, 1, SHAPE(N_SENSOR), "(N_SENSOR,)");
    NEED(s);
    if (xs_[0] < 8) {
        PyErr_Format(PyExc_ValueError, "%s: x must hold at least the 8 states of the robot", fn);
        FAIL;
    }
    NEED(block(fn, "ib", ib, 2, xs_[0]) && block(fn, "im", im, 3, xs_[0]) && block(fn, "ir", ir, 8, xs_[0]));
    memcpy(sensor, s, sizeof sensor);
    fl_filter_sensor(kin, x, ib, im, p, sensor, acc);
    double r0 = fl_filter_resolver(x, ir, p, 0), r1 = fl_filter_resolver(x, ir, p, 1);
    release(&b);
    return Py_BuildValue("{s:(dd),s:(dd)}", "sensor", acc[0], acc[1], "resolver", r0, r1);
}

static PyMethodDef methods[] = {
    {"rhs", py_rhs, METH_VARARGS, "rhs(x, tau_m, t, force, p, e, out): x' into out."},
    {"rk4_interval", py_rk4_interval, METH_VARARGS, "rk4_interval(x, tau_m, t0, ts, n_sub, p, e) -> refined."},
    {"observe", py_observe, METH_VARARGS, "observe(x, k, qm_noise, p, e, out) -> status."},
    {"plant_sample", py_plant_sample, METH_VARARGS, "plant_sample(x, tau_m, k, ts, n_sub, p, e, out) -> refined."},
    {"closed_loop", py_closed_loop, METH_VARARGS,
     "closed_loop(p, e, qm_ref, tau_ffw, qm_noise, x0, ts, n_sub, out, x) -> (status, k_fail, refined)."},
    {"plant", py_plant, METH_VARARGS, "plant(x, tau_m, ts, n_sub, p, e, s, noise, out, meas) -> Plant."},
    {"sensor_record", py_sensor_record, METH_VARARGS,
     "sensor_record(qa, qa_dot, qa_ddot, p, s, tcp, acc, acc_mount)."},
    {"deflection_ode", py_deflection_ode, METH_VARARGS, "deflection_ode(tau, tau_dot, p, ts, n_sub, out)."},
    {"inverse_kinematics_taylor", py_inverse_kinematics_taylor, METH_VARARGS,
     "inverse_kinematics_taylor(P, l1, l2, sign, min_manipulability, qa) -> (unreachable, singular, wraps)."},
    {"motor_reference", py_motor_reference, METH_VARARGS,
     "motor_reference(qa, dq, tau_arm, p, qm_ref, qm_ref_dot, tau_ffw)."},
    {"arm_torque_derivatives", py_arm_torque_derivatives, METH_VARARGS, "arm_torque_derivatives(qa, p, out)."},
    {"time_law", py_time_law, METH_VARARGS, "time_law(tau, law, duration_powers, out)."},
    {"line_coefficients", py_line_coefficients, METH_VARARGS,
     "line_coefficients(t, t0, duration, a, b, law, duration_powers, inv_factorial, out)."},
    {"jet_derivatives", py_jet_derivatives, METH_VARARGS, "jet_derivatives(c, factorials, out)."},
    {"jet_sin_cos", py_jet_sin_cos, METH_VARARGS, "jet_sin_cos(u, s, c)."},
    {"filter_pass", py_filter_pass, METH_VARARGS,
     "filter_pass(p, e, settings, qm_meas, acc_meas, tau_m, x0, p0, ts, n_sub, idm, ib, im, ir, store, jw, "
     "xs, xps, Ps, Pps, Phis, white, score_cov) -> (logdet, k_fail)."},
    {"rts_pass", py_rts_pass, METH_VARARGS, "rts_pass(xs, xps, Ps, Pps, Phis, xm, Pm) -> k_fail."},
    {"_test_terms", py_test_terms, METH_VARARGS,
     "_test_terms(p, e, i, x, s1, c1, tau_m) -> {spring, friction, ripple_torque, resolver_error} at x (tests only)."},
    {"_test_pid", py_test_pid, METH_VARARGS, "_test_pid(k, err, tau_ffw, ts, kp, ki, kd, state, i) (tests only)."},
    {"_test_rotated", py_test_rotated, METH_VARARGS, "_test_rotated(s, c, d) -> (sin, cos) of a + d (tests only)."},
    {"_test_angles", py_test_angles, METH_VARARGS,
     "_test_angles(x, a0, p, e): the angles of x, rotated from a0 unless None (tests only)."},
    {"_test_specific_force", py_test_specific_force, METH_VARARGS,
     "_test_specific_force(x, a1, a2, p, s) -> (ax, az) (tests only)."},
    {"_test_filter_model", py_test_filter_model, METH_VARARGS,
     "_test_filter_model(x, kin, ib, im, ir, p, s) -> {sensor, resolver}: the filter's measurement model (tests only)."},
    {NULL, NULL, 0, NULL},
};

static int exec_module(PyObject *m)
{
    static const struct {
        const char *name;
        long value;
    } ints[] = {
#define I(name) {#name, name}
        I(ETA), I(JM), I(K_LOW), I(K_HIGH), I(PSI), I(K3), I(M0), I(D), I(F_D), I(F_C), I(MU_K), I(BETA), I(ALPHA),
        I(L), I(KP), I(KI), I(KD), I(ARM), I(INV_INERTIA), I(N_ROBOT),
        I(RIPPLE_ON), I(A_C), I(A_T1), I(A_T2), I(A_T3), I(C_RIP), I(T_1), I(T_2), I(T_3), I(PHI_C), I(PHI_T1),
        I(PHI_T2), I(PHI_T3), I(RESOLVER_ON), I(A_R1), I(A_R2), I(PHI_R2), I(CHIRP_ON), I(A_MD1), I(A_MD2), I(F0),
        I(F1), I(T_END), I(FORCE_ON), I(FX), I(FZ), I(T_ON), I(T_OFF), I(RIPPLE_HARMONIC), I(RIPPLE_BASE), I(N_C),
        I(N_T1), I(N_T2), I(N_T3), I(W_SIN_C), I(W_SIN_T1), I(W_SIN_T2), I(W_SIN_T3), I(W_COS_C), I(W_COS_T1),
        I(W_COS_T2), I(W_COS_T3), I(COS_PHI_R2), I(SIN_PHI_R2), I(N_EFFECTS),
        I(QA), I(QA_DOT), I(QA_DDOT), I(QM), I(QM_MEAS), I(TAU_M), I(U_M), I(QM_RESOLVER), I(TAU_RIPPLE),
        I(TAU_CHIRP), I(N_OUT), I(E_SUM), I(E_PREV), I(OK), I(NON_FINITE), I(DEFLECTION),
        I(S_RX), I(S_RZ), I(S_DPHI), I(S_G), I(N_SENSOR), I(QM_NOISE), I(ACC_OFFSET), I(ACC_NOISE), I(N_NOISE),
        I(MEAS_QM), I(MEAS_ACC), I(N_MEAS),
        I(EKF_R_QM), I(EKF_R_ACC), I(EKF_Q_TORQUE), I(EKF_Q_TORQUE_REL), I(EKF_Q_ARM), I(EKF_G), I(EKF_JM_ETA1),
        I(EKF_JM_ETA2), I(EKF_Q_OFFSET), I(EKF_Q_DISTURBANCE), I(N_EKF), I(REFINE), I(EKF_PHI_STEPS),
        I(N_ANGLES),
#undef I
    };
    static const struct {
        const char *name;
        double value;
    } floats[] = {
#define F(name) {#name, name}
        F(MAX_DEFLECTION), F(FRICTION_SWITCH), F(FD_ANGLE), F(FD_RATE), F(FD_TORQUE), F(FD_ACCEL), F(FD_MOUNT),
#undef F
    };
    for (size_t j = 0; j < sizeof ints / sizeof ints[0]; j++)
        if (PyModule_AddIntConstant(m, ints[j].name, ints[j].value) < 0)
            return -1;
    for (size_t j = 0; j < sizeof floats / sizeof floats[0]; j++) {
        PyObject *v = PyFloat_FromDouble(floats[j].value);
        if (!v || PyModule_AddObject(m, floats[j].name, v) < 0) {
            Py_XDECREF(v);
            return -1;
        }
    }
    if (PyModule_AddStringConstant(m, "SOURCE_HASH", FLEXARM_SOURCE_HASH) < 0)
        return -1;
    PyObject *tp = PyType_FromSpec(&plant_spec);
    if (!tp || PyModule_AddObject(m, "Plant", tp) < 0) {
        Py_XDECREF(tp);
        return -1;
    }
    return 0;
}

static PyModuleDef_Slot slots[] = {
    {Py_mod_exec, exec_module},
    {0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "flexarm._native",
    .m_doc = "flexarm's compiled kernels (C, built at install time from csrc/); flexarm._kernel wraps them.",
    .m_size = 0,
    .m_methods = methods,
    .m_slots = slots,
};

PyMODINIT_FUNC PyInit__native(void)
{
    return PyModuleDef_Init(&module);
}
