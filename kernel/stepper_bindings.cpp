// SPDX-License-Identifier: Apache-2.0
//
// pybind11 bindings of the compiled fixed-step HOP stepper: class _kernel.HopStepper.
// Python side: dynamic_predictor/compiled_stepper.py (which takes every constant from the
// Python HOPMethod and core/newton.py, core/hop.py).
#include "stepper_bindings.hpp"

#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "binding_utils.hpp"
#include "bound_kernel.hpp"
#include "chart_map.hpp"
#include "hop_stepper.hpp"
#include "step_inputs.hpp"

namespace py = pybind11;

namespace dp_kernel {

namespace {


std::vector<double> to_vec(const Arr& a) { return {a.data(), a.data() + a.size()}; }

// An integer index array argument (RobotModel._lin_q, ...).
using IdxArr = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

// The bound stepper: the core plus the lock serialising runs (the GIL is released in run),
// and the model's chart layout for run_step (set_chart_layout).
struct BoundStepper {
  std::unique_ptr<HopStepper> core;
  std::unique_ptr<std::mutex> lock = std::make_unique<std::mutex>();
  ChartLayout layout;
};

std::vector<int> to_index(const IdxArr& a, int bound, const char* name) {
  if (a.ndim() != 1) throw std::invalid_argument(std::string(name) + ": must be 1-D");
  std::vector<int> out(a.data(), a.data() + a.size());
  for (int i : out)
    if (i < 0 || i >= bound) throw std::invalid_argument(std::string(name) + ": out of range");
  return out;
}

// A command argument of run_step: (q_des, v_des, tau_ff, kp, kd) of a CommandSchedule
// (samples, na) and the indices of the samples in effect at the mid-time and at the end.
struct CommandArg {
  std::vector<Arr> arrays;
  CommandRow mid, end;
};

CommandRow command_row(const std::vector<Arr>& a, py::ssize_t i, int na) {
  return CommandRow{a[0].data() + i * na, a[1].data() + i * na, a[2].data() + i * na,
                    a[3].data() + i * na, a[4].data() + i * na};
}

std::optional<CommandArg> command_arg(const py::object& o, int na) {
  if (o.is_none()) return std::nullopt;
  const py::tuple t = o.cast<py::tuple>();
  if (t.size() != 7)
    throw std::invalid_argument("command: (q_des, v_des, tau_ff, kp, kd, i_mid, i_end)");
  CommandArg c;
  for (int i = 0; i < 5; ++i) c.arrays.push_back(t[i].cast<Arr>());
  const py::ssize_t m = c.arrays[0].ndim() == 2 ? c.arrays[0].shape(0) : -1;
  for (const Arr& a : c.arrays) check_shape(a, {m, na}, "command");
  const py::ssize_t i_mid = t[5].cast<py::ssize_t>(), i_end = t[6].cast<py::ssize_t>();
  if (i_mid < 0 || i_mid >= m || i_end < 0 || i_end >= m)
    throw std::invalid_argument("command: sample index out of range");
  c.mid = command_row(c.arrays, i_mid, na);
  c.end = command_row(c.arrays, i_end, na);
  return c;
}

// A torque argument: (values (samples, nv) of a TorqueSchedule, i_mid, i_end).
struct TorqueArg {
  Arr values;
  const double* mid = nullptr;
  const double* end = nullptr;
};

std::optional<TorqueArg> torque_arg(const py::object& o, int nv) {
  if (o.is_none()) return std::nullopt;
  const py::tuple t = o.cast<py::tuple>();
  if (t.size() != 3) throw std::invalid_argument("torque: (values, i_mid, i_end)");
  TorqueArg a;
  a.values = t[0].cast<Arr>();
  check_shape(a.values, {-1, nv}, "torque");
  const py::ssize_t m = a.values.shape(0);
  const py::ssize_t i_mid = t[1].cast<py::ssize_t>(), i_end = t[2].cast<py::ssize_t>();
  if (i_mid < 0 || i_mid >= m || i_end < 0 || i_end >= m)
    throw std::invalid_argument("torque: sample index out of range");
  a.mid = a.values.data() + i_mid * nv;
  a.end = a.values.data() + i_end * nv;
  return a;
}

ModelGains model_gains(const Arr& kp, const Arr& kd, const Arr& stiffness, const Arr& damping,
                       const Arr& rest, int nv) {
  check_shape(kp, {nv}, "kp");
  check_shape(kd, {nv}, "kd");
  check_shape(stiffness, {nv}, "stiffness");
  check_shape(damping, {nv}, "damping");
  check_shape(rest, {nv}, "rest_position");
  return ModelGains{kp.data(), kd.data(), stiffness.data(), damping.data(), rest.data()};
}

const char* status_name(int s) {
  switch (s) {
    case HopRunResult::kFinished: return "finished";
    case HopRunResult::kRecentre: return "recentre";
    case HopRunResult::kFailed: return "failed";
    default: return "step_limit";
  }
}

py::dict counters_dict(const HopCounters& c) {
  py::dict d;
  d["residual_evaluations"] = c.nfev;
  d["jacobian_evaluations"] = c.njev;
  d["lu_decompositions"] = c.nlu;
  d["newton_iterations"] = c.nnewton;
  d["failed_solves"] = c.nfailed;
  d["kernel_residual_seconds"] = c.t_residual;
  d["kernel_partials_seconds"] = c.t_partials;
  return d;
}

}  // namespace

void register_stepper(py::module_& m) {
  m.def(
      "base_chart_to_pin",
      [](Arr q0, Arr x, Arr xd, Arr xdd) {
        check_shape(q0, {7}, "q0");
        check_shape(x, {6}, "x");
        check_shape(xd, {6}, "x_dot");
        check_shape(xdd, {6}, "x_ddot");
        Arr q(std::vector<py::ssize_t>{7}), v(std::vector<py::ssize_t>{6}),
            a(std::vector<py::ssize_t>{6});
        base_chart_to_pin(q0.data(), x.data(), xd.data(), xdd.data(), q.mutable_data(),
                          v.mutable_data(), a.mutable_data());
        return py::make_tuple(q, v, a);
      },
      py::arg("q0"), py::arg("x"), py::arg("x_dot"), py::arg("x_ddot"),
      "chart.base_chart_to_pin in C++ (kernel/chart_map.cpp): (q (7), v (6), a (6)).");
  py::class_<BoundStepper>(m, "HopStepper",
                           "Compiled fixed-step HOP stepper (kernel/hop_stepper.hpp).")
      .def(py::init([](int nv, int p, int q, int g, int pp, int D, Arr L, Arr M, Arr Cy, Arr Csel, Arr Ca,
                       Arr binom, int max_iter, double max_rate, double first_update_factor,
                       int full_iter_factor, double recompute_rate, Arr lu_keep,
                       double last_step_tol, double t_bound_tol, int lu_key_digits) {
             check_shape(L, {q, -1}, "L");
             const py::ssize_t K = L.shape(1);
             check_shape(M, {q, q + 1}, "M");
             check_shape(Cy, {K, q, q}, "C_y_pair");
             check_shape(Csel, {K, q, q}, "C_sel");
             check_shape(Ca, {K, q, q}, "C_a");
             check_shape(binom, {D + 1, D + 1}, "binom");
             check_shape(lu_keep, {-1}, "lu_keep");
             HopMethodData md;
             md.p = p;
             md.q = q;
             md.g = g;
             md.pp = pp;
             md.D = D;
             md.K = static_cast<int>(K);
             md.L = to_vec(L);
             md.M = to_vec(M);
             md.Cy = to_vec(Cy);
             md.Csel = to_vec(Csel);
             md.Ca = to_vec(Ca);
             md.binom = to_vec(binom);
             HopConstants c;
             c.max_iter = max_iter;
             c.max_rate = max_rate;
             c.first_update_factor = first_update_factor;
             c.full_iter_factor = full_iter_factor;
             c.recompute_rate = recompute_rate;
             c.lu_keep = to_vec(lu_keep);
             if (lu_key_digits < 1 || lu_key_digits > 17)
               throw std::invalid_argument("lu_key_digits must be in [1, 17]");
             c.lu_key_digits = lu_key_digits;
             c.last_step_tol = last_step_tol;
             c.t_bound_tol = t_bound_tol;
             BoundStepper s;
             s.core = std::make_unique<HopStepper>(nv, std::move(md), std::move(c));
             return s;
           }),
           py::arg("nv"), py::arg("p"), py::arg("q"), py::arg("g"), py::arg("pp"), py::arg("D"),
           py::arg("L"), py::arg("M"),
           py::arg("C_y_pair"), py::arg("C_sel"), py::arg("C_a"), py::arg("binom"),
           py::arg("max_iter"), py::arg("max_rate"), py::arg("first_update_factor"),
           py::arg("full_iter_factor"), py::arg("recompute_rate"), py::arg("lu_keep"),
           py::arg("last_step_tol"), py::arg("t_bound_tol"), py::arg("lu_key_digits"))
      .def_property_readonly("nv", [](const BoundStepper& s) { return s.core->nv(); })
      .def_property_readonly(
          "counters", [](const BoundStepper& s) { return counters_dict(s.core->totals()); },
          "Work since construction (residual/Jacobian evaluations, LUs, Newton iterations, "
          "failed solves; steady-clock seconds inside the kernel's residual and "
          "residual-and-partials calls).")
      .def_property_readonly("lu_cache_size",
                             [](const BoundStepper& s) { return s.core->lu_cache_size(); })
      .def("clear_lu_cache",
           [](BoundStepper& s) {
             std::lock_guard<std::mutex> guard(*s.lock);
             s.core->clear_lu_cache();
           })
      .def(
          "run",
          [](BoundStepper& s, BoundKernel& k, Arr q_centre, Arr stiff, Arr damp, Arr B,
             double t, double t_bound, double h_fixed, double h_first, Arr Yf, Arr Vf,
             Arr guess, Arr y, double rtol, Arr atol, double newton_tol, bool full_newton,
             std::optional<double> max_chart_angle, int max_steps) {
            const int nv = s.core->nv();
            if (k.core->nv() != nv) throw std::invalid_argument("kernel nv mismatch");
            check_shape(q_centre, {k.nq}, "q_centre");
            check_shape(stiff, {nv}, "stiffness");
            check_shape(damp, {nv}, "damping");
            check_shape(B, {-1, nv}, "B");
            check_shape(Yf, {s.core->n_start_rows(), nv}, "Yf");
            check_shape(Vf, {s.core->n_start_rows(), nv}, "Vf");
            check_shape(guess, {s.core->n_unknowns()}, "guess");
            check_shape(y, {2 * nv}, "y");
            check_shape(atol, {2 * nv}, "atol");
            if (!(h_fixed > 0.0 && h_first > 0.0 && t_bound > t))
              throw std::invalid_argument("need h > 0 and t_bound > t");
            HopRunInput in;
            in.q_centre = q_centre.data();
            in.stiffness = stiff.data();
            in.damping = damp.data();
            in.B = B.data();
            in.nb = static_cast<int>(B.shape(0));
            in.t = t;
            in.t_bound = t_bound;
            in.h_fixed = h_fixed;
            in.h_first = h_first;
            in.Yf = Yf.data();
            in.Vf = Vf.data();
            in.guess = guess.data();
            in.y = y.data();
            in.rtol = rtol;
            in.atol = atol.data();
            in.newton_tol = newton_tol;
            in.full_newton = full_newton;
            in.check_chart = max_chart_angle.has_value();
            in.max_chart_angle = max_chart_angle.value_or(0.0);
            in.max_steps = max_steps;
            HopRunResult r;
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> g1(*s.lock);
              std::lock_guard<std::mutex> g2(*k.lock);
              r = s.core->run(*k.core, in);
            }
            const py::ssize_t ns = r.n_steps;
            Arr coeffs({ns, static_cast<py::ssize_t>(s.core->n_coeff_rows()),
                        static_cast<py::ssize_t>(2 * nv)});
            std::copy(r.coeffs.begin(), r.coeffs.end(), coeffs.mutable_data());
            Arr t0(std::vector<py::ssize_t>{ns}), hs(std::vector<py::ssize_t>{ns});
            std::copy(r.t0.begin(), r.t0.end(), t0.mutable_data());
            std::copy(r.h.begin(), r.h.end(), hs.mutable_data());
            Arr yo(std::vector<py::ssize_t>{2 * nv});
            std::copy(r.y.begin(), r.y.end(), yo.mutable_data());
            py::dict out = counters_dict(r.work);
            out["status"] = status_name(r.status);
            out["message"] = r.message;
            out["steps"] = r.n_steps;
            out["t"] = r.t;
            out["t0"] = t0;
            out["h"] = hs;
            out["coeffs"] = coeffs;
            out["y"] = yo;
            return out;
          },
          py::arg("kernel"), py::arg("q_centre"), py::arg("stiffness"), py::arg("damping"),
          py::arg("B"), py::arg("t"), py::arg("t_bound"), py::arg("h_fixed"),
          py::arg("h_first"), py::arg("Yf"), py::arg("Vf"), py::arg("guess"), py::arg("y"),
          py::arg("rtol"), py::arg("atol"), py::arg("newton_tol"), py::arg("full_newton"),
          py::arg("max_chart_angle"), py::arg("max_steps"),
          "Run fixed steps of one input segment; returns a dict (status 'finished', "
          "'recentre', 'failed' or 'step_limit', message, steps, t, t0, h, coeffs (steps, "
          "D+1, 2 nv) = [Y | V], y, and the work counters of this run).")
      .def(
          "set_chart_layout",
          [](BoundStepper& s, int nq, bool floating, IdxArr lin_q, IdxArr lin_v, IdxArr cont_q,
             IdxArr cont_v, IdxArr act) {
            const int nv = s.core->nv();
            ChartLayout L;
            L.nq = nq;
            L.nv = nv;
            L.floating = floating;
            L.lin_q = to_index(lin_q, nq, "lin_q");
            L.lin_v = to_index(lin_v, nv, "lin_v");
            L.cont_q = to_index(cont_q, nq - 1, "cont_q");
            L.cont_v = to_index(cont_v, nv, "cont_v");
            L.act = to_index(act, nv, "act");
            if (L.lin_q.size() != L.lin_v.size() || L.cont_q.size() != L.cont_v.size())
              throw std::invalid_argument("chart layout: index arrays of unequal length");
            if (floating && (nq < 7 || nv < 6))
              throw std::invalid_argument("chart layout: a free-flyer needs nq >= 7, nv >= 6");
            L.set = true;
            std::lock_guard<std::mutex> guard(*s.lock);
            s.layout = std::move(L);
          },
          py::arg("nq"), py::arg("floating_base"), py::arg("lin_q"), py::arg("lin_v"),
          py::arg("cont_q"), py::arg("cont_v"), py::arg("act"),
          "The model's chart layout (RobotModel._lin_q, _lin_v, _cont_q, _cont_v and "
          "floating_base) and its actuated joints' velocity indices, for run_step, "
          "chart_to_pin, input_rows and end_torque.")
      .def(
          "chart_to_pin",
          [](BoundStepper& s, Arr q0, Arr x, Arr xd, Arr xdd) {
            const ChartLayout& L = s.layout;
            if (!L.set) throw std::invalid_argument("chart_to_pin: no chart layout set");
            check_shape(q0, {L.nq}, "q0");
            check_shape(x, {L.nv}, "x");
            check_shape(xd, {L.nv}, "x_dot");
            check_shape(xdd, {L.nv}, "x_ddot");
            Arr q(std::vector<py::ssize_t>{L.nq}), v(std::vector<py::ssize_t>{L.nv}),
                a(std::vector<py::ssize_t>{L.nv});
            chart_to_pin(L, q0.data(), x.data(), xd.data(), xdd.data(), q.mutable_data(),
                         v.mutable_data(), a.mutable_data());
            return py::make_tuple(q, v, a);
          },
          py::arg("q0"), py::arg("x"), py::arg("x_dot"), py::arg("x_ddot"),
          "RobotModel.chart_to_pin (with x_dot and x_ddot) in C++, on the chart layout: the "
          "map run_step applies to its end state. Returns (q, v, a).")
      .def(
          "run_step",
          [](BoundStepper& s, BoundKernel& k, Arr q0, Arr v0, Arr kp, Arr kd, Arr stiffness,
             Arr damping, Arr rest, py::object command, py::object torque, double t,
             double t_bound, double h, double rtol, Arr atol, double newton_tol,
             bool full_newton, int max_steps, std::optional<double> state_check) {
            // run() of one fixed step from the chart centre q0 (x = 0, chart velocity v0)
            // with the start data of g = p (one row) and a zero guess, as
            // Predictor.predict_step passed them to run(); then the end of the step
            // polynomial (x = sum of the Y rows, x_dot = sum of the V rows, x_ddot =
            // sum_r r V_r / h) mapped to Pinocchio's (q, v, a) on the chart layout.
            const int nv = s.core->nv();
            if (k.core->nv() != nv) throw std::invalid_argument("kernel nv mismatch");
            if (s.core->n_start_rows() != 1)
              throw std::invalid_argument("run_step needs the multi-integral method (g = p)");
            const ChartLayout& L = s.layout;
            if (!L.set || L.nq != k.nq || L.nv != nv)
              throw std::invalid_argument("run_step: no chart layout of this model set");
            check_shape(q0, {k.nq}, "q0");
            check_shape(v0, {nv}, "v0");
            check_shape(atol, {2 * nv}, "atol");
            const ModelGains gains = model_gains(kp, kd, stiffness, damping, rest, nv);
            const int na = static_cast<int>(L.act.size());
            const auto cmd = command_arg(command, na);
            const auto trq = torque_arg(torque, nv);
            if (!(h > 0.0 && t_bound > t))
              throw std::invalid_argument("need h > 0 and t_bound > t");
            if (state_check) {
              // the cheap test of a valid state (Predictor.predict_step): all entries
              // finite and, for a free-flyer, |norm^2 - 1| of the quaternion below the band
              bool valid = true;
              for (int i = 0; i < k.nq; ++i) valid = valid && std::isfinite(q0.data()[i]);
              for (int i = 0; i < nv; ++i) valid = valid && std::isfinite(v0.data()[i]);
              if (valid && L.floating) {
                const double* u = q0.data() + 3;
                const double n2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3];
                valid = std::fabs(n2 - 1.0) < *state_check;
              }
              if (!valid)
                return py::tuple(py::make_tuple("invalid", std::string(), py::none(),
                                                py::none(), py::none(), py::none(), 0, 0, 0,
                                                0, 0, 0));
            }
            const int Dp1 = s.core->n_coeff_rows();
            Arr q(std::vector<py::ssize_t>{k.nq}), v(std::vector<py::ssize_t>{nv}),
                a(std::vector<py::ssize_t>{nv}), tau(std::vector<py::ssize_t>{nv});
            HopRunResult r;
            bool ok = false;
            // B and the feedback terms of the input pieces at the mid-time; the model's
            // arrays are read with the GIL held (as the Python code read them)
            std::vector<double> B(nv), stiff(nv), damp(nv);
            step_rows(nv, L.act, gains, cmd ? &cmd->mid : nullptr, trq ? trq->mid : nullptr,
                      B.data(), stiff.data(), damp.data());
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> g1(*s.lock);
              std::lock_guard<std::mutex> g2(*k.lock);
              std::vector<double> Yf(nv, 0.0), guess(s.core->n_unknowns(), 0.0), y(2 * nv, 0.0);
              std::copy(v0.data(), v0.data() + nv, y.begin() + nv);
              HopRunInput in;
              in.q_centre = q0.data();
              in.stiffness = stiff.data();
              in.damping = damp.data();
              in.B = B.data();
              in.nb = 1;
              in.t = t;
              in.t_bound = t_bound;
              in.h_fixed = h;
              in.h_first = h;
              in.Yf = Yf.data();
              in.Vf = v0.data();
              in.guess = guess.data();
              in.y = y.data();
              in.rtol = rtol;
              in.atol = atol.data();
              in.newton_tol = newton_tol;
              in.full_newton = full_newton;
              in.max_steps = max_steps;
              r = s.core->run(*k.core, in);
              ok = r.status == HopRunResult::kFinished && r.n_steps == 1;
              if (ok) {
                // the sums of Predictor.predict_step: coeffs.sum(axis=0) row by row, and
                // (k @ coeffs) / h
                std::vector<double> x(nv), xd(nv), xdd(nv, 0.0);
                const double* co = r.coeffs.data();
                for (int c = 0; c < nv; ++c) {
                  x[c] = co[c];
                  xd[c] = co[nv + c];
                }
                for (int rr = 1; rr < Dp1; ++rr)
                  for (int c = 0; c < nv; ++c) {
                    x[c] += co[(rr * 2) * nv + c];
                    xd[c] += co[(rr * 2 + 1) * nv + c];
                  }
                for (int rr = 0; rr < Dp1; ++rr)
                  for (int c = 0; c < nv; ++c)
                    xdd[c] += static_cast<double>(rr) * co[(rr * 2 + 1) * nv + c];
                for (int c = 0; c < nv; ++c) xdd[c] /= h;
                chart_to_pin(L, q0.data(), x.data(), xd.data(), xdd.data(), q.mutable_data(),
                             v.mutable_data(), a.mutable_data());
              }
            }
            py::object qo = py::none(), vo = py::none(), ao = py::none(), to = py::none();
            if (ok) {
              end_torque(L, gains, cmd ? &cmd->end : nullptr, trq ? trq->end : nullptr,
                         q.data(), v.data(), tau.mutable_data());
              qo = q;
              vo = v;
              ao = a;
              to = tau;
            }
            return py::tuple(py::make_tuple(status_name(r.status), r.message, qo, vo, ao, to,
                                            r.work.nnewton, r.work.nfev, r.work.njev,
                                            r.work.nlu, r.work.nfailed, r.n_steps));
          },
          py::arg("kernel"), py::arg("q0"), py::arg("v0"), py::arg("kp"), py::arg("kd"),
          py::arg("stiffness"), py::arg("damping"), py::arg("rest_position"),
          py::arg("command"), py::arg("torque"), py::arg("t"), py::arg("t_bound"),
          py::arg("h"), py::arg("rtol"), py::arg("atol"), py::arg("newton_tol"),
          py::arg("full_newton"), py::arg("max_steps"), py::arg("state_check") = py::none(),
          "One fixed step from (q0, v0) to t_bound (multi-integral method, needs "
          "set_chart_layout), the GIL released. kp ... rest_position: the model's (nv); "
          "command: None or (q_des, v_des, tau_ff, kp, kd, i_mid, i_end) of a "
          "CommandSchedule, torque: None or (values, i_mid, i_end) of a TorqueSchedule "
          "(the samples in effect at the mid-time and at t_bound). Returns (status, message, "
          "q, v, a, tau, newton_iterations, residual_evaluations, jacobian_evaluations, "
          "lu_decompositions, failed_solves, steps); q, v, a and the applied torque tau "
          "are None unless the step finished in one step. state_check (a band b): first "
          "test that q0, v0 are finite and, on a free-flyer, |norm(q0[3:7])^2 - 1| < b; "
          "status 'invalid' (nothing run) when they are not.")
      .def(
          "input_rows",
          [](BoundStepper& s, Arr kp, Arr kd, Arr stiffness, Arr damping, Arr rest,
             py::object command, py::object torque) {
            const ChartLayout& L = s.layout;
            if (!L.set) throw std::invalid_argument("input_rows: no chart layout set");
            const int nv = L.nv;
            const ModelGains gains = model_gains(kp, kd, stiffness, damping, rest, nv);
            const auto cmd = command_arg(command, static_cast<int>(L.act.size()));
            const auto trq = torque_arg(torque, nv);
            Arr B(std::vector<py::ssize_t>{nv}), st(std::vector<py::ssize_t>{nv}),
                dm(std::vector<py::ssize_t>{nv});
            step_rows(nv, L.act, gains, cmd ? &cmd->mid : nullptr, trq ? trq->mid : nullptr,
                      B.mutable_data(), st.mutable_data(), dm.mutable_data());
            return py::make_tuple(B, st, dm);
          },
          py::arg("kp"), py::arg("kd"), py::arg("stiffness"), py::arg("damping"),
          py::arg("rest_position"), py::arg("command"), py::arg("torque"),
          "(B, stiffness, damping) that run_step computes for its inputs (the samples at "
          "i_mid).")
      .def(
          "end_torque",
          [](BoundStepper& s, Arr q, Arr v, Arr kp, Arr kd, py::object command,
             py::object torque) {
            const ChartLayout& L = s.layout;
            if (!L.set) throw std::invalid_argument("end_torque: no chart layout set");
            check_shape(q, {L.nq}, "q");
            check_shape(v, {L.nv}, "v");
            check_shape(kp, {L.nv}, "kp");
            check_shape(kd, {L.nv}, "kd");
            const ModelGains gains{kp.data(), kd.data(), nullptr, nullptr, nullptr};
            const auto cmd = command_arg(command, static_cast<int>(L.act.size()));
            const auto trq = torque_arg(torque, L.nv);
            Arr tau(std::vector<py::ssize_t>{L.nv});
            end_torque(L, gains, cmd ? &cmd->end : nullptr, trq ? trq->end : nullptr,
                       q.data(), v.data(), tau.mutable_data());
            return tau;
          },
          py::arg("q"), py::arg("v"), py::arg("kp"), py::arg("kd"), py::arg("command"),
          py::arg("torque"),
          "The applied torque run_step returns for the end state (q, v) (the samples at "
          "i_end).")
      .def(
          "run_steps",
          [](BoundStepper& s, BoundKernel& k, Arr Q0, Arr V0, Arr stiff, Arr damp, Arr B,
             Arr t0, Arr dt, double rtol, Arr atol, double newton_tol, bool full_newton,
             int max_steps) {
            // N independent single steps [t0_i, t0_i + dt_i], each from its own state (chart
            // centred on Q0[i], x = 0, x_dot = V0[i]) with constant applied torque B[i] and
            // feedback terms stiff[i], damp[i]; the start data of g = p (one row) and a zero
            // guess, as Predictor.predict_step passes them to run().
            const int nv = s.core->nv();
            if (k.core->nv() != nv) throw std::invalid_argument("kernel nv mismatch");
            if (s.core->n_start_rows() != 1)
              throw std::invalid_argument("run_steps needs the multi-integral method (g = p)");
            check_shape(Q0, {-1, k.nq}, "Q0");
            const py::ssize_t N = Q0.shape(0);
            check_shape(V0, {N, nv}, "V0");
            check_shape(stiff, {N, nv}, "stiffness");
            check_shape(damp, {N, nv}, "damping");
            check_shape(B, {N, nv}, "B");
            check_shape(t0, {N}, "t0");
            check_shape(dt, {N}, "dt");
            check_shape(atol, {2 * nv}, "atol");
            for (py::ssize_t i = 0; i < N; ++i)
              if (!(dt.data()[i] > 0.0)) throw std::invalid_argument("need dt > 0");
            const int Dp1 = s.core->n_coeff_rows();
            Arr X({N, static_cast<py::ssize_t>(nv)}), XD({N, static_cast<py::ssize_t>(nv)}),
                XDD({N, static_cast<py::ssize_t>(nv)});
            py::array_t<int> status(N), iters(N), nfev(N), njev(N), nlu(N), nfail(N);
            Arr secs(std::vector<py::ssize_t>{N});
            std::vector<std::string> messages(static_cast<std::size_t>(N));
            {
              py::gil_scoped_release rel;
              std::lock_guard<std::mutex> g1(*s.lock);
              std::lock_guard<std::mutex> g2(*k.lock);
              std::vector<double> Yf(nv, 0.0), guess(s.core->n_unknowns(), 0.0), y(2 * nv);
              for (py::ssize_t i = 0; i < N; ++i) {
                const auto start = std::chrono::steady_clock::now();
                const double* v0 = V0.data() + i * nv;
                const double h = dt.data()[i];
                std::fill(y.begin(), y.begin() + nv, 0.0);
                std::copy(v0, v0 + nv, y.begin() + nv);
                HopRunInput in;
                in.q_centre = Q0.data() + i * k.nq;
                in.stiffness = stiff.data() + i * nv;
                in.damping = damp.data() + i * nv;
                in.B = B.data() + i * nv;
                in.nb = 1;
                in.t = t0.data()[i];
                in.t_bound = in.t + h;
                in.h_fixed = h;
                in.h_first = h;
                in.Yf = Yf.data();
                in.Vf = v0;
                in.guess = guess.data();
                in.y = y.data();
                in.rtol = rtol;
                in.atol = atol.data();
                in.newton_tol = newton_tol;
                in.full_newton = full_newton;
                in.max_steps = max_steps;
                const HopRunResult r = s.core->run(*k.core, in);
                const bool ok = r.status == HopRunResult::kFinished && r.n_steps == 1;
                status.mutable_data()[i] = ok ? 0 : 1;
                if (!ok) messages[i] = r.message.empty() ? status_name(r.status) : r.message;
                iters.mutable_data()[i] = static_cast<int>(r.work.nnewton);
                nfev.mutable_data()[i] = static_cast<int>(r.work.nfev);
                njev.mutable_data()[i] = static_cast<int>(r.work.njev);
                nlu.mutable_data()[i] = static_cast<int>(r.work.nlu);
                nfail.mutable_data()[i] = static_cast<int>(r.work.nfailed);
                double* x = X.mutable_data() + i * nv;
                double* xd = XD.mutable_data() + i * nv;
                double* xdd = XDD.mutable_data() + i * nv;
                for (int c = 0; c < nv; ++c) x[c] = xd[c] = xdd[c] = 0.0;
                if (ok) {
                  // end of the step polynomial: sum of the scaled coefficients, and the
                  // velocity's derivative sum_k k V_k / dt
                  const double* co = r.coeffs.data();
                  for (int rr = 0; rr < Dp1; ++rr)
                    for (int c = 0; c < nv; ++c) {
                      const double yv = co[(rr * 2) * nv + c], vv = co[(rr * 2 + 1) * nv + c];
                      x[c] += yv;
                      xd[c] += vv;
                      xdd[c] += rr * vv / h;
                    }
                }
                secs.mutable_data()[i] = std::chrono::duration<double>(
                    std::chrono::steady_clock::now() - start).count();
              }
            }
            py::dict out;
            out["status"] = status;
            out["messages"] = messages;
            out["x"] = X;
            out["x_dot"] = XD;
            out["x_ddot"] = XDD;
            out["newton_iterations"] = iters;
            out["residual_evaluations"] = nfev;
            out["jacobian_evaluations"] = njev;
            out["lu_decompositions"] = nlu;
            out["failed_solves"] = nfail;
            out["seconds"] = secs;
            return out;
          },
          py::arg("kernel"), py::arg("Q0"), py::arg("V0"), py::arg("stiffness"),
          py::arg("damping"), py::arg("B"), py::arg("t0"), py::arg("dt"), py::arg("rtol"),
          py::arg("atol"), py::arg("newton_tol"), py::arg("full_newton"), py::arg("max_steps"),
          "N independent one-step runs (multi-integral method): each from its own state and "
          "inputs, to t0[i] + dt[i]. Returns a dict of arrays: status (0 ok, 1 failed; "
          "messages[i] says why), the chart state at the end x, x_dot, x_ddot (N, nv; zero "
          "when failed), the per-step work counters and seconds.");
}

}  // namespace dp_kernel
