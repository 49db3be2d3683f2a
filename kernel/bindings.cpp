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
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include "binding_utils.hpp"
#include "bound_kernel.hpp"
#include "residual_terms.hpp"
#include "engine_bindings.hpp"
#include "taylor_rnea.hpp"

namespace py = pybind11;
using dp_kernel::Arr;
using dp_kernel::Body;
using dp_kernel::check_shape;
using dp_kernel::TaylorRnea;

namespace {

using IArr = py::array_t<int, py::array::c_style | py::array::forcecast>;

std::unique_ptr<TaylorRnea> make_kernel(IArr parent, IArr type, Arr axis, Arr Rp, Arr pp,
                                        Arr mass, Arr com, Arr Ic, Arr armature, Arr gravity,
                                        IArr qidx, IArr qkind, int nq) {
  const py::ssize_t nb = parent.shape(0);
  check_shape(axis, {nb, 3}, "axis");
  check_shape(Rp, {nb, 3, 3}, "placement_rotation");
  check_shape(pp, {nb, 3}, "placement_translation");
  check_shape(mass, {nb}, "mass");
  check_shape(com, {nb, 3}, "com");
  check_shape(Ic, {nb, 3, 3}, "inertia");
  check_shape(armature, {nb}, "armature");
  check_shape(gravity, {3}, "gravity");
  if (type.shape(0) != nb || qidx.shape(0) != nb || qkind.shape(0) != nb)
    throw std::invalid_argument("type/qidx/qkind: wrong shape");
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
    B.qidx = qidx.at(b);
    B.qkind = qkind.at(b);
    const int need = B.qkind == dp_kernel::kQContinuous ? 2 : 1;
    if (B.qkind != dp_kernel::kQNone && (B.qidx < 0 || B.qidx + need > nq))
      throw std::invalid_argument("qidx out of range");
  }
  std::array<double, 3> g{gravity.at(0), gravity.at(1), gravity.at(2)};
  return std::make_unique<TaylorRnea>(std::move(bodies), g);
}

struct Inputs {
  int nv, nx, nvc, L;
};

// The bound kernel: the core plus Pinocchio's nq (to check q0); see bound_kernel.hpp.
using Kernel = dp_kernel::BoundKernel;

Inputs check_inputs(const Kernel& kk, const Arr& q0, const Arr& X, const Arr& V, int K,
                    const Arr& stiff, const Arr& damp, const Arr& B) {
  const TaylorRnea& k = *kk.core;
  const int nv = k.nv();
  if (K < 0) throw std::invalid_argument("order must be >= 0");
  check_shape(q0, {kk.nq}, "q0");
  check_shape(X, {-1, nv}, "X");
  check_shape(V, {-1, nv}, "V");
  check_shape(stiff, {nv}, "stiffness");
  check_shape(damp, {nv}, "damping");
  check_shape(B, {-1, nv}, "B");
  return Inputs{nv, static_cast<int>(X.shape(0)), static_cast<int>(V.shape(0)), K + 1};
}

void add_linear_terms(const Inputs& in, const double* th0, const Arr& X, const Arr& V,
                      const Arr& stiff, const Arr& damp, const Arr& B, double* E) {
  dp_kernel::add_linear_terms(in.L, in.nv, in.nx, in.nvc, static_cast<int>(B.shape(0)), th0,
                              X.data(), V.data(), stiff.data(), damp.data(), B.data(), E);
}

// Free-flyer chart terms of the frozen (t = 0) blocks; see _freeflyer_chart_correction in
// dynamic_predictor/model/kernel.py for the derivation. dq, dv: (nv, nv) row-major, corrected
// in place; da: Pinocchio's symmetric mass matrix; tau: base wrench; xd, xdd: chart velocity
// and acceleration of the base at x = 0.
void cross3(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

void freeflyer_frozen(int nv, double* dq, double* dv, const double* da, const double* tau,
                      const double* xd, const double* xdd) {
  const double* u = xd;
  const double* w = xd + 3;
  const double ad = w[0], bd = w[1], cd = w[2];
  // dJr/dth_m (3x3 row-major) for m = a, b, c
  double dJr[3][9] = {{0}, {0}, {0}};
  dJr[1][2 * 3 + 0] = 1.0;   // column 0 = e_z
  dJr[2][1 * 3 + 0] = -1.0;  // column 0 = -e_y
  dJr[2][0 * 3 + 1] = 1.0;   // column 1 = e_x
  const double dcang[3][3] = {{0, 0, 0}, {-ad * bd, 0, 0}, {-ad * cd, -bd * cd, 0}};
  std::vector<double> tv(static_cast<std::size_t>(nv) * 6);
  for (int r = 0; r < nv; ++r)
    for (int c = 0; c < 6; ++c) tv[r * 6 + c] = dv[r * nv + c];
  for (int m = 0; m < 3; ++m) {
    double em[3] = {0, 0, 0};
    em[m] = 1.0;
    // G_m = diag(-[e_m]x, dJr_m): G xd, G xdd, G^T tau
    double Gxd[6], Gxdd[6], GTt[6], tmp[3];
    cross3(em, xd, tmp);
    for (int i = 0; i < 3; ++i) Gxd[i] = -tmp[i];
    cross3(em, xdd, tmp);
    for (int i = 0; i < 3; ++i) Gxdd[i] = -tmp[i];
    cross3(em, tau, tmp);  // (-[e_m]x)^T f = e_m x f
    for (int i = 0; i < 3; ++i) GTt[i] = tmp[i];
    for (int i = 0; i < 3; ++i) {
      Gxd[3 + i] = 0.0;
      Gxdd[3 + i] = 0.0;
      GTt[3 + i] = 0.0;
      for (int j = 0; j < 3; ++j) {
        Gxd[3 + i] += dJr[m][i * 3 + j] * xd[3 + j];
        Gxdd[3 + i] += dJr[m][i * 3 + j] * xdd[3 + j];
        GTt[3 + i] += dJr[m][j * 3 + i] * tau[3 + j];
      }
    }
    // dc/dth_m = (-(dJr_m w) x u + w x (e_m x u), dcang_m)
    double dc[6], Jw[3], emu[3], t1[3], t2[3];
    for (int i = 0; i < 3; ++i) Jw[i] = Gxd[3 + i];
    cross3(Jw, u, t1);
    cross3(em, u, emu);
    cross3(w, emu, t2);
    for (int i = 0; i < 3; ++i) {
      dc[i] = -t1[i] + t2[i];
      dc[3 + i] = dcang[m][i];
    }
    for (int r = 0; r < nv; ++r) {
      double col = 0.0;
      for (int c = 0; c < 6; ++c)
        col += tv[r * 6 + c] * Gxd[c] + da[r * nv + c] * (Gxdd[c] + dc[c]);
      if (r < 6) col += GTt[r];
      dq[r * nv + 3 + m] += col;
    }
  }
  // dv[:, 0:6] += da[:, 0:6] Cv
  double Cv[36] = {0};
  const double W[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  const double U[9] = {0, -u[2], u[1], u[2], 0, -u[0], -u[1], u[0], 0};
  const double Q[9] = {0, cd, bd, -cd, 0, -ad, bd, ad, 0};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      Cv[i * 6 + j] = -W[i * 3 + j];
      Cv[i * 6 + 3 + j] = U[i * 3 + j];
      Cv[(3 + i) * 6 + 3 + j] = Q[i * 3 + j];
    }
  for (int r = 0; r < nv; ++r)
    for (int c = 0; c < 6; ++c) {
      double acc = 0.0;
      for (int m = 0; m < 6; ++m) acc += da[r * nv + m] * Cv[m * 6 + c];
      dv[r * nv + c] += acc;
    }
}

}  // namespace

PYBIND11_MODULE(_kernel, m) {
  m.doc() = "Taylor-mode RNEA kernel of dynamic_predictor (see kernel/taylor_rnea.hpp).";
  py::class_<Kernel>(m, "TaylorRnea")
      .def(py::init([](IArr parent, IArr type, Arr axis, Arr Rp, Arr pp, Arr mass, Arr com,
                       Arr Ic, Arr armature, Arr gravity, IArr qidx, IArr qkind, int nq) {
             Kernel k{make_kernel(parent, type, axis, Rp, pp, mass, com, Ic, armature, gravity,
                                  qidx, qkind, nq),
                      nq, {}, std::make_unique<std::mutex>()};
             k.theta0.assign(k.core->nv(), 0.0);
             return k;
           }),
           py::arg("parent"), py::arg("type"), py::arg("axis"), py::arg("placement_rotation"),
           py::arg("placement_translation"), py::arg("mass"), py::arg("com"),
           py::arg("inertia"), py::arg("armature"), py::arg("gravity"), py::arg("qidx"),
           py::arg("qkind"), py::arg("nq"))
      .def_property_readonly("nv", [](const Kernel& k) { return k.core->nv(); })
      .def_property_readonly("n_residual_sweeps",
                             [](const Kernel& k) { return k.core->n_residual_sweeps(); })
      .def_property_readonly("n_tangent_sweeps",
                             [](const Kernel& k) { return k.core->n_tangent_sweeps(); })
      .def(
          "set_freeflyer",
          [](Kernel& k, Arr R, Arr p) {
            check_shape(R, {3, 3}, "R");
            check_shape(p, {3}, "p");
            std::lock_guard<std::mutex> guard(*k.lock);
            k.core->set_freeflyer(R.data(), p.data());
          },
          py::arg("R"), py::arg("p"),
          "Body 0 starts a free-flyer chart with this Pinocchio joint placement.")
      .def(
          "set_contacts",
          [](Kernel& k, IArr body, Arr r, Arr normal, double height, double stiffness,
             double damping, double smoothing, double friction, double slip_velocity) {
            const py::ssize_t m = body.shape(0);
            check_shape(r, {m, 3}, "r");
            check_shape(normal, {3}, "normal");
            std::vector<dp_kernel::ContactPoint> pts(m);
            for (py::ssize_t i = 0; i < m; ++i) {
              pts[i].body = body.at(i);
              for (int c = 0; c < 3; ++c) pts[i].r[c] = r.at(i, c);
            }
            dp_kernel::ContactLaw law{stiffness, damping, smoothing, friction, slip_velocity};
            std::lock_guard<std::mutex> guard(*k.lock);
            k.core->set_contacts(std::move(pts), normal.data(), height, law);
          },
          py::arg("body"), py::arg("r"), py::arg("normal"), py::arg("height"),
          py::arg("stiffness"), py::arg("damping"), py::arg("smoothing"), py::arg("friction"),
          py::arg("slip_velocity"),
          "Contact points (kernel body, position in its frame; none = no contact), ground "
          "plane n.x = height and the law of dynamic_predictor/model/contact.py.")
      .def_property_readonly("n_contacts", [](const Kernel& k) { return k.core->ncontacts(); })
      .def(
          "contact_partials",
          [](Kernel& kk, Arr q0, Arr X, Arr V, int K) {
            const int nv = kk.core->nv();
            if (K < 0) throw std::invalid_argument("order must be >= 0");
            check_shape(q0, {kk.nq}, "q0");
            check_shape(X, {-1, nv}, "X");
            check_shape(V, {-1, nv}, "V");
            const int L = K + 1;
            Arr E({L, nv});
            Arr Dq({L, nv, nv});
            Arr Dv({L, nv, nv});
            double* th = kk.theta0.data();
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> guard(*kk.lock);
              kk.core->centre_chart(q0.data(), th);
              kk.core->contact_partials(th, X.data(), static_cast<int>(X.shape(0)), V.data(),
                                        static_cast<int>(V.shape(0)), K, E.mutable_data(),
                                        Dq.mutable_data(), Dv.mutable_data());
            }
            return py::make_tuple(E, Dq, Dv);
          },
          py::arg("q0"), py::arg("X"), py::arg("V"), py::arg("order"),
          "Contact terms alone: series of -J^T f and their exact partials (E, Dq, Dv).")
      .def(
          "chart_offsets",
          [](Kernel& k, Arr q0) {
            check_shape(q0, {k.nq}, "q0");
            Arr th(std::vector<py::ssize_t>{k.core->nv()});
            std::lock_guard<std::mutex> guard(*k.lock);
            k.core->centre_chart(q0.data(), th.mutable_data());
            return th;
          },
          py::arg("q0"), "Chart offsets theta0 at q0 (and re-centre the free-flyer chart).")
      .def(
          "residual",
          [](Kernel& kk, Arr q0, Arr X, Arr V, int K, Arr stiff, Arr damp, Arr B) {
            const Inputs in = check_inputs(kk, q0, X, V, K, stiff, damp, B);
            Arr E({in.L, in.nv});
            double* e = E.mutable_data();
            double* th = kk.theta0.data();
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> guard(*kk.lock);
              kk.core->centre_chart(q0.data(), th);
              kk.core->residual(th, X.data(), in.nx, V.data(), in.nvc, K, e);
              add_linear_terms(in, th, X, V, stiff, damp, B, e);
            }
            return E;
          },
          py::arg("q0"), py::arg("X"), py::arg("V"), py::arg("order"), py::arg("stiffness"),
          py::arg("damping"), py::arg("B"))
      .def(
          "residual_and_partials",
          [](Kernel& kk, Arr q0, Arr X, Arr V, int K, Arr stiff, Arr damp, Arr B) {
            const Inputs in = check_inputs(kk, q0, X, V, K, stiff, damp, B);
            Arr E({in.L, in.nv});
            Arr Dq({in.L, in.nv, in.nv});
            Arr Dv({in.L, in.nv, in.nv});
            Arr Ma({in.L, in.nv, in.nv});
            double* e = E.mutable_data();
            double* dq = Dq.mutable_data();
            double* dv = Dv.mutable_data();
            double* th = kk.theta0.data();
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> guard(*kk.lock);
              kk.core->centre_chart(q0.data(), th);
              kk.core->residual_and_partials(th, X.data(), in.nx, V.data(), in.nvc, K, e, dq,
                                             dv, Ma.mutable_data());
              add_linear_terms(in, th, X, V, stiff, damp, B, e);
            }
            dp_kernel::add_linear_partials(in.nv, stiff.data(), damp.data(), dq, dv);
            return py::make_tuple(E, Dq, Dv, Ma);
          },
          py::arg("q0"), py::arg("X"), py::arg("V"), py::arg("order"), py::arg("stiffness"),
          py::arg("damping"), py::arg("B"));

  m.def(
      "freeflyer_frozen",
      [](Arr dq, Arr dv, Arr da, Arr tau, Arr xd, Arr xdd) {
        const py::ssize_t nv = dq.shape(0);
        check_shape(dq, {nv, nv}, "dq");
        check_shape(dv, {nv, nv}, "dv");
        check_shape(da, {nv, nv}, "da");
        check_shape(tau, {-1}, "tau");
        check_shape(xd, {-1}, "xd");
        check_shape(xdd, {-1}, "xdd");
        if (nv < 6 || tau.shape(0) < 6 || xd.shape(0) < 6 || xdd.shape(0) < 6)
          throw std::invalid_argument("free-flyer needs nv >= 6");
        Arr oq({nv, nv}), ov({nv, nv});
        std::memcpy(oq.mutable_data(), dq.data(), sizeof(double) * nv * nv);
        std::memcpy(ov.mutable_data(), dv.data(), sizeof(double) * nv * nv);
        freeflyer_frozen(static_cast<int>(nv), oq.mutable_data(), ov.mutable_data(), da.data(),
                         tau.data(), xd.data(), xdd.data());
        return py::make_tuple(oq, ov);
      },
      py::arg("dq"), py::arg("dv"), py::arg("da"), py::arg("tau_base"), py::arg("xd"),
      py::arg("xdd"),
      "Add the free-flyer chart terms to Pinocchio's RNEA derivatives at x = 0.");

  dp_kernel::register_engine(m);
}
