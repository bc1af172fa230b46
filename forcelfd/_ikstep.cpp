// forcelfd._ikstep: the teleop mapping's per-cycle step (target pose, damped least-squares IK,
// velocity scaling, joint clamps) in one call, on Pinocchio's own C++ algorithms
// (computeFrameJacobian, which runs the forward kinematics; log3, exp3) and Eigen's Cholesky.
//
// The same equations as forcelfd.teleop.TeleopMapping's Python step (its module docstring),
// in the same order; the results agree with it to rounding (tests/test_teleop.py).  It exists
// because the Python step is about 25 numpy and Pinocchio calls of a few microseconds each, and
// on the 1 kHz wall-clock loop that call overhead, not the arithmetic, is most of the compute
// stage (docs/benchmarks.md).  Header-only use of Pinocchio: the model is rebuilt here from the
// Python model's joints and frame (revolute joints only; anything else raises and the caller
// keeps the Python step), so nothing links against the Python package's binaries.
//
// Interface (all arrays float64; matrices row-major (3, 3), any strides):
//   new(axes: str, parents, placements (nj, 12), frame_parent, frame_placement (12,),
//       lo, hi, dq_max, dt, gain_per_dt, damping2, pos_map (3,3), rot_map (3,3),
//       rotation_scale, world: bool) -> capsule
//   reset(cap, q)                               the held target; clutch released
//   engage(cap, p_h0, R_h0, p_ref, R_ref)       references of an engaged clutch
//   step(cap, p_h, R_h, out (30,)) -> saturated
//        out = [p_target (3), R_target (9), pose_error (6), q_target (6), dq_cmd (6)]
// Placements are [R (9, row-major), p (3)].

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#if __has_include(<pinocchio/spatial/explog.hpp>)  // Pinocchio 3
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/spatial/explog.hpp>
#else  // Pinocchio 4: one header per module
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>
#endif
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <Eigen/Cholesky>
#include <Eigen/QR>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

namespace {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Mat6x = Eigen::Matrix<double, 6, Eigen::Dynamic>;

const char *CAPSULE = "forcelfd._ikstep.Stepper";

struct Stepper {
  pinocchio::Model model;
  pinocchio::Data data;
  pinocchio::FrameIndex fid = 0;
  int n = 0;
  std::vector<double> lo, hi, dq_max, inv_dq_max;
  double dt = 0.001, inv_dt = 1000.0, gain_per_dt = 500.0, damping2 = 1e-4, rot_scale = 1.0;
  Mat3 pos_map, rot_map;
  bool world = true, outside = false;
  Eigen::VectorXd q, dq;  // dq: the step's joint velocity (preallocated: no heap use per step)
  Mat6x J;
  Vec3 p_h0, p_ref;
  Mat3 R_h0_T, R_ref;
};

// Read exactly `count` float64s from any buffer (1-D or 2-D, any strides, row-major order).
bool read_doubles(PyObject *obj, Py_ssize_t count, double *dst, const char *name) {
  Py_buffer view;
  if (PyObject_GetBuffer(obj, &view, PyBUF_STRIDES | PyBUF_FORMAT) != 0) return false;
  bool ok = view.itemsize == 8 && view.format != nullptr && std::string(view.format) == "d";
  Py_ssize_t total = 1;
  for (int i = 0; i < view.ndim; ++i) total *= view.shape[i];
  ok = ok && total == count && view.ndim >= 1 && view.ndim <= 2;
  if (!ok) {
    PyBuffer_Release(&view);
    PyErr_Format(PyExc_ValueError, "%s must be %zd float64 numbers", name, count);
    return false;
  }
  const char *base = static_cast<const char *>(view.buf);
  if (view.ndim == 1) {
    for (Py_ssize_t i = 0; i < count; ++i) dst[i] = *reinterpret_cast<const double *>(base + i * view.strides[0]);
  } else {
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i < view.shape[0]; ++i)
      for (Py_ssize_t j = 0; j < view.shape[1]; ++j)
        dst[k++] = *reinterpret_cast<const double *>(base + i * view.strides[0] + j * view.strides[1]);
  }
  PyBuffer_Release(&view);
  return true;
}

bool read_vector(PyObject *obj, std::vector<double> &dst, Py_ssize_t count, const char *name) {
  dst.assign(count, 0.0);
  return read_doubles(obj, count, dst.data(), name);
}

bool read_mat3(PyObject *obj, Mat3 &m, const char *name) {
  double v[9];
  if (!read_doubles(obj, 9, v, name)) return false;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) m(i, j) = v[3 * i + j];
  return true;
}

bool read_vec3(PyObject *obj, Vec3 &p, const char *name) {
  double v[3];
  if (!read_doubles(obj, 3, v, name)) return false;
  p << v[0], v[1], v[2];
  return true;
}

pinocchio::SE3 placement(const double *v) {
  Mat3 R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = v[3 * i + j];
  return pinocchio::SE3(R, Vec3(v[9], v[10], v[11]));
}

Stepper *get(PyObject *cap) {
  return static_cast<Stepper *>(PyCapsule_GetPointer(cap, CAPSULE));
}

void destroy(PyObject *cap) {
  delete static_cast<Stepper *>(PyCapsule_GetPointer(cap, CAPSULE));
}

// The stepper of a call's first argument, after checking the argument count (nullptr: error set).
Stepper *stepper_of(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t expected, const char *usage) {
  if (nargs != expected) {
    PyErr_SetString(PyExc_TypeError, usage);
    return nullptr;
  }
  return get(args[0]);
}

void update_outside(Stepper &s) {
  s.outside = false;
  for (int i = 0; i < s.n; ++i)
    if (s.q[i] < s.lo[i] || s.q[i] > s.hi[i]) s.outside = true;
}

PyObject *py_new(PyObject *, PyObject *const *args, Py_ssize_t nargs) {
  if (nargs != 15) {
    PyErr_SetString(PyExc_TypeError, "new() takes 15 arguments");
    return nullptr;
  }
  const char *axes = PyUnicode_AsUTF8(args[0]);
  if (axes == nullptr) return nullptr;
  const Py_ssize_t nj = static_cast<Py_ssize_t>(std::string(axes).size());
  PyObject *parents = PySequence_Fast(args[1], "parents must be a sequence");
  if (parents == nullptr) return nullptr;
  if (PySequence_Fast_GET_SIZE(parents) != nj) {
    Py_DECREF(parents);
    PyErr_SetString(PyExc_ValueError, "parents must have one entry per joint");
    return nullptr;
  }
  std::vector<long> parent(nj);
  for (Py_ssize_t i = 0; i < nj; ++i) parent[i] = PyLong_AsLong(PySequence_Fast_GET_ITEM(parents, i));
  Py_DECREF(parents);
  if (PyErr_Occurred()) return nullptr;

  auto *s = new Stepper();
  std::vector<double> pl(nj * 12), fpl(12);
  bool ok = read_doubles(args[2], nj * 12, pl.data(), "placements") &&
            read_doubles(args[4], 12, fpl.data(), "frame_placement");
  const long frame_parent = ok ? PyLong_AsLong(args[3]) : 0;
  ok = ok && !PyErr_Occurred();
  for (Py_ssize_t i = 0; ok && i < nj; ++i) {
    const pinocchio::JointIndex par = static_cast<pinocchio::JointIndex>(parent[i]);
    const pinocchio::SE3 M = placement(&pl[12 * i]);
    const std::string name = "j" + std::to_string(i + 1);
    switch (axes[i]) {
      case 'X': s->model.addJoint(par, pinocchio::JointModelRX(), M, name); break;
      case 'Y': s->model.addJoint(par, pinocchio::JointModelRY(), M, name); break;
      case 'Z': s->model.addJoint(par, pinocchio::JointModelRZ(), M, name); break;
      default:
        PyErr_Format(PyExc_ValueError, "joint %zd: only revolute X, Y or Z joints are compiled", i + 1);
        ok = false;
    }
  }
  if (ok && (frame_parent < 1 || frame_parent > nj)) {
    PyErr_SetString(PyExc_ValueError, "frame_parent must be a joint index");
    ok = false;
  }
  if (ok) {
    s->fid = s->model.addFrame(pinocchio::Frame("sensor", static_cast<pinocchio::JointIndex>(frame_parent), 0,
                                                placement(fpl.data()), pinocchio::OP_FRAME));
    s->n = s->model.nq;
    s->data = pinocchio::Data(s->model);
    s->J = Mat6x::Zero(6, s->model.nv);
    s->q = Eigen::VectorXd::Zero(s->n);
    s->dq = Eigen::VectorXd::Zero(s->n);
    ok = read_vector(args[5], s->lo, s->n, "lo") && read_vector(args[6], s->hi, s->n, "hi") &&
         read_vector(args[7], s->dq_max, s->n, "dq_max");
  }
  if (ok) {
    s->inv_dq_max.resize(s->n);
    for (int i = 0; i < s->n; ++i) s->inv_dq_max[i] = 1.0 / s->dq_max[i];
    s->dt = PyFloat_AsDouble(args[8]);
    s->gain_per_dt = PyFloat_AsDouble(args[9]);
    s->damping2 = PyFloat_AsDouble(args[10]);
    s->rot_scale = PyFloat_AsDouble(args[13]);
    s->world = PyObject_IsTrue(args[14]) == 1;
    ok = !PyErr_Occurred() && read_mat3(args[11], s->pos_map, "pos_map") && read_mat3(args[12], s->rot_map, "rot_map");
    s->inv_dt = 1.0 / s->dt;
  }
  if (!ok) {
    delete s;
    return nullptr;
  }
  PyObject *cap = PyCapsule_New(s, CAPSULE, destroy);
  if (cap == nullptr) delete s;
  return cap;
}

PyObject *py_reset(PyObject *, PyObject *const *args, Py_ssize_t nargs) {
  Stepper *s = stepper_of(args, nargs, 2, "reset(cap, q)");
  if (s == nullptr || !read_doubles(args[1], s->n, s->q.data(), "q")) return nullptr;
  update_outside(*s);
  Py_RETURN_NONE;
}

PyObject *py_engage(PyObject *, PyObject *const *args, Py_ssize_t nargs) {
  Stepper *s = stepper_of(args, nargs, 5, "engage(cap, p_h0, R_h0, p_ref, R_ref)");
  Mat3 R_h0;
  if (s == nullptr || !read_vec3(args[1], s->p_h0, "p_h0") || !read_mat3(args[2], R_h0, "R_h0") ||
      !read_vec3(args[3], s->p_ref, "p_ref") || !read_mat3(args[4], s->R_ref, "R_ref"))
    return nullptr;
  s->R_h0_T = R_h0.transpose();
  Py_RETURN_NONE;
}

PyObject *py_step(PyObject *, PyObject *const *args, Py_ssize_t nargs) {
  Stepper *s = stepper_of(args, nargs, 4, "step(cap, p_h, R_h, out)");
  Vec3 p_h;
  Mat3 R_h;
  if (s == nullptr || !read_vec3(args[1], p_h, "p_h") || !read_mat3(args[2], R_h, "R_h")) return nullptr;
  Py_buffer out;
  if (PyObject_GetBuffer(args[3], &out, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) != 0) return nullptr;
  if (out.len != 30 * 8) {
    PyBuffer_Release(&out);
    PyErr_SetString(PyExc_ValueError, "out must be 30 contiguous float64 numbers");
    return nullptr;
  }
  double *o = static_cast<double *>(out.buf);

  // target pose (TeleopMapping._target)
  const Vec3 p_t = s->p_ref + s->pos_map * (p_h - s->p_h0);
  Mat3 R_t;
  if (s->world) {
    const Vec3 w = pinocchio::log3(Mat3(R_h * s->R_h0_T));
    R_t = pinocchio::exp3(Vec3(s->rot_map * w)) * s->R_ref;
  } else {
    const Vec3 w = pinocchio::log3(Mat3(s->R_h0_T * R_h));
    R_t = s->R_ref * pinocchio::exp3(Vec3(s->rot_scale * w));
  }
  // damped least squares (TeleopMapping._ik_step)
  pinocchio::computeFrameJacobian(s->model, s->data, s->q, s->fid, pinocchio::LOCAL_WORLD_ALIGNED, s->J);
  const pinocchio::SE3 &oMf = s->data.oMf[s->fid];
  Vec6 err;
  err.head<3>() = p_t - oMf.translation();
  err.tail<3>() = pinocchio::log3(Mat3(R_t * oMf.rotation().transpose()));
  const Mat6 A = s->J * s->J.transpose() + s->damping2 * Mat6::Identity();
  const Vec6 b = err * s->gain_per_dt;
  Eigen::LLT<Mat6> llt(A);
  Vec6 x;
  if (llt.info() == Eigen::Success) {
    x = llt.solve(b);
  } else {  // zero damping at a singularity: least squares, as the Python step falls back to
    x = A.completeOrthogonalDecomposition().solve(b);
  }
  Eigen::VectorXd &dq = s->dq;
  dq.noalias() = s->J.transpose() * x;
  double ratio = 0.0;
  for (int i = 0; i < s->n; ++i) ratio = std::max(ratio, std::abs(dq[i]) * s->inv_dq_max[i]);
  const bool saturated = ratio > 1.0;
  if (saturated) {
    const double k = 1.0 / ratio;
    for (int i = 0; i < s->n; ++i) dq[i] = dq[i] * k;
  }
  // integrate and clamp (TeleopMapping._integrate)
  bool still_outside = false;
  for (int i = 0; i < s->n; ++i) {
    const double a = s->q[i], l = s->lo[i], h = s->hi[i];
    double q1;
    if (s->outside) {
      q1 = std::min(std::max(a + dq[i] * s->dt, std::min(l, a)), std::max(h, a));
      still_outside = still_outside || q1 < l || q1 > h;
    } else {
      q1 = std::min(std::max(a + dq[i] * s->dt, l), h);
    }
    o[24 + i] = std::min(std::max((q1 - a) * s->inv_dt, -s->dq_max[i]), s->dq_max[i]);
    o[18 + i] = q1;
    s->q[i] = q1;
  }
  if (s->outside) s->outside = still_outside;
  for (int i = 0; i < 3; ++i) {
    o[i] = p_t[i];
    for (int j = 0; j < 3; ++j) o[3 + 3 * i + j] = R_t(i, j);
  }
  for (int i = 0; i < 6; ++i) o[12 + i] = err[i];
  PyBuffer_Release(&out);
  return PyBool_FromLong(saturated);
}

PyMethodDef methods[] = {
    {"new", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_new)), METH_FASTCALL,
     "Build a stepper from a revolute arm's joints, its sensor frame and the mapping's constants."},
    {"reset", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_reset)), METH_FASTCALL,
     "Hold at q: the joint target the next step integrates from."},
    {"engage", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_engage)), METH_FASTCALL,
     "The clutch's references: handle pose and end-effector pose at the press."},
    {"step", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_step)), METH_FASTCALL,
     "One cycle: target pose, damped least-squares step, velocity scaling, clamps; returns saturated."},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ikstep",
                      "The teleop mapping's step on Pinocchio's C++ algorithms (forcelfd.teleop).", -1, methods};

}  // namespace

PyMODINIT_FUNC PyInit__ikstep(void) { return PyModule_Create(&module); }
