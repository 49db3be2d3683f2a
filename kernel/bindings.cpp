// SPDX-License-Identifier: Apache-2.0
//
// pybind11 bindings of the Taylor-mode RNEA kernel: module dynamic_predictor.model._kernel.
//
// The residual returned to Python is
//   E[k] = RNEA[k] + stiffness * (theta0 * [k == 0] + X[k]) + damping * V[k] - B[k],
// where B collects every state-independent applied torque coefficient (feed-forward,
// actuator set-points times gains, spring rest torques, external torques).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "taylor_rnea.hpp"

namespace py = pybind11;
using dp_kernel::Body;
using dp_kernel::TaylorRnea;

namespace {

using Arr = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IArr = py::array_t<int, py::array::c_style | py::array::forcecast>;

void check_shape(const Arr& a, std::vector<py::ssize_t> shape, const char* name) {
  if (a.ndim() != static_cast<py::ssize_t>(shape.size()))
    throw std::invalid_argument(std::string(name) + ": wrong number of dimensions");
  for (std::size_t i = 0; i < shape.size(); ++i)
    if (shape[i] >= 0 && a.shape(i) != shape[i])
      throw std::invalid_argument(std::string(name) + ": wrong shape");
}

std::unique_ptr<TaylorRnea> make_kernel(IArr parent, IArr type, Arr axis, Arr Rp, Arr pp,
                                        Arr mass, Arr com, Arr Ic, Arr armature, Arr gravity) {
  const py::ssize_t nb = parent.shape(0);
  check_shape(axis, {nb, 3}, "axis");
  check_shape(Rp, {nb, 3, 3}, "placement_rotation");
  check_shape(pp, {nb, 3}, "placement_translation");
  check_shape(mass, {nb}, "mass");
  check_shape(com, {nb, 3}, "com");
  check_shape(Ic, {nb, 3, 3}, "inertia");
  check_shape(armature, {nb}, "armature");
  check_shape(gravity, {3}, "gravity");
  if (type.shape(0) != nb) throw std::invalid_argument("type: wrong shape");
  std::vector<Body> bodies(nb);
  for (py::ssize_t b = 0; b < nb; ++b) {
    Body& B = bodies[b];
    B.parent = parent.at(b);
    B.type = type.at(b);
    if (B.type != dp_kernel::kRevolute && B.type != dp_kernel::kPrismatic)
      throw std::invalid_argument("unsupported joint type");
    for (int r = 0; r < 3; ++r) {
      B.u[r] = axis.at(b, r);
      B.pp[r] = pp.at(b, r);
      B.com[r] = com.at(b, r);
      for (int c = 0; c < 3; ++c) {
        B.Rp[r * 3 + c] = Rp.at(b, r, c);
        B.Ic[r * 3 + c] = Ic.at(b, r, c);
      }
    }
    B.mass = mass.at(b);
    B.massless = (B.mass == 0.0);
    if (B.massless) {
      for (int i = 0; i < 9; ++i)
        if (B.Ic[i] != 0.0) B.massless = false;
    }
    B.vidx = static_cast<int>(b);
    B.armature = armature.at(b);
  }
  std::array<double, 3> g{gravity.at(0), gravity.at(1), gravity.at(2)};
  return std::make_unique<TaylorRnea>(std::move(bodies), g);
}

struct Inputs {
  int nv, nx, nvc, L;
};

Inputs check_inputs(const TaylorRnea& k, const Arr& theta0, const Arr& X, const Arr& V, int K,
                    const Arr& stiff, const Arr& damp, const Arr& B) {
  const int nv = k.nv();
  if (K < 0) throw std::invalid_argument("order must be >= 0");
  check_shape(theta0, {nv}, "theta0");
  check_shape(X, {-1, nv}, "X");
  check_shape(V, {-1, nv}, "V");
  check_shape(stiff, {nv}, "stiffness");
  check_shape(damp, {nv}, "damping");
  check_shape(B, {-1, nv}, "B");
  return Inputs{nv, static_cast<int>(X.shape(0)), static_cast<int>(V.shape(0)), K + 1};
}

void add_linear_terms(const Inputs& in, const Arr& theta0, const Arr& X, const Arr& V,
                      const Arr& stiff, const Arr& damp, const Arr& B, double* E) {
  const double* th0 = theta0.data();
  const double* x = X.data();
  const double* v = V.data();
  const double* ks = stiff.data();
  const double* ds = damp.data();
  const double* b = B.data();
  const int nb = static_cast<int>(B.shape(0));
  for (int k = 0; k < in.L; ++k) {
    double* e = E + k * in.nv;
    for (int i = 0; i < in.nv; ++i) {
      double q = (k < in.nx) ? x[k * in.nv + i] : 0.0;
      if (k == 0) q += th0[i];
      double val = ks[i] * q;
      if (k < in.nvc) val += ds[i] * v[k * in.nv + i];
      if (k < nb) val -= b[k * in.nv + i];
      e[i] += val;
    }
  }
}

}  // namespace

PYBIND11_MODULE(_kernel, m) {
  m.doc() = "Taylor-mode RNEA kernel of dynamic_predictor (see kernel/taylor_rnea.hpp).";
  py::class_<TaylorRnea>(m, "TaylorRnea")
      .def(py::init(&make_kernel), py::arg("parent"), py::arg("type"), py::arg("axis"),
           py::arg("placement_rotation"), py::arg("placement_translation"), py::arg("mass"),
           py::arg("com"), py::arg("inertia"), py::arg("armature"), py::arg("gravity"))
      .def_property_readonly("nv", &TaylorRnea::nv)
      .def_property_readonly("n_residual_sweeps", &TaylorRnea::n_residual_sweeps)
      .def_property_readonly("n_tangent_sweeps", &TaylorRnea::n_tangent_sweeps)
      .def(
          "set_placement",
          [](TaylorRnea& k, int b, Arr R, Arr p) {
            check_shape(R, {3, 3}, "R");
            check_shape(p, {3}, "p");
            k.set_placement(b, R.data(), p.data());
          },
          py::arg("body"), py::arg("R"), py::arg("p"))
      .def(
          "residual",
          [](TaylorRnea& k, Arr theta0, Arr X, Arr V, int K, Arr stiff, Arr damp, Arr B) {
            const Inputs in = check_inputs(k, theta0, X, V, K, stiff, damp, B);
            Arr E({in.L, in.nv});
            double* e = E.mutable_data();
            {
              py::gil_scoped_release rel;
              k.residual(theta0.data(), X.data(), in.nx, V.data(), in.nvc, K, e);
            }
            add_linear_terms(in, theta0, X, V, stiff, damp, B, e);
            return E;
          },
          py::arg("theta0"), py::arg("X"), py::arg("V"), py::arg("order"),
          py::arg("stiffness"), py::arg("damping"), py::arg("B"))
      .def(
          "residual_and_partials",
          [](TaylorRnea& k, Arr theta0, Arr X, Arr V, int K, Arr stiff, Arr damp, Arr B) {
            const Inputs in = check_inputs(k, theta0, X, V, K, stiff, damp, B);
            Arr E({in.L, in.nv});
            Arr Dq({in.L, in.nv, in.nv});
            Arr Dv({in.L, in.nv, in.nv});
            Arr Ma({in.L, in.nv, in.nv});
            double* e = E.mutable_data();
            double* dq = Dq.mutable_data();
            double* dv = Dv.mutable_data();
            {
              py::gil_scoped_release rel;
              k.residual_and_partials(theta0.data(), X.data(), in.nx, V.data(), in.nvc, K, e,
                                      dq, dv, Ma.mutable_data());
            }
            add_linear_terms(in, theta0, X, V, stiff, damp, B, e);
            const double* ks = stiff.data();
            const double* ds = damp.data();
            for (int i = 0; i < in.nv; ++i) {
              dq[i * in.nv + i] += ks[i];
              dv[i * in.nv + i] += ds[i];
            }
            return py::make_tuple(E, Dq, Dv, Ma);
          },
          py::arg("theta0"), py::arg("X"), py::arg("V"), py::arg("order"),
          py::arg("stiffness"), py::arg("damping"), py::arg("B"));
}
