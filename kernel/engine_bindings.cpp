// SPDX-License-Identifier: Apache-2.0
//
// pybind11 bindings of the prediction engine (engine.hpp): class _kernel.Engine.
// Python side: dynamic_predictor/predictor/engine.py (which takes every constant from the
// Python HOPMethod and core/newton.py, core/hop.py).
#include "engine_bindings.hpp"

#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <chrono>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "binding_utils.hpp"
#include "bound_kernel.hpp"
#include "engine.hpp"

namespace py = pybind11;

namespace dp_kernel {

namespace {

using IdxArr = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

std::vector<double> to_vec(const Arr& a) { return {a.data(), a.data() + a.size()}; }

std::vector<int> to_index(const IdxArr& a, int bound, const char* name) {
  if (a.ndim() != 1) throw std::invalid_argument(std::string(name) + ": must be 1-D");
  std::vector<int> out(a.data(), a.data() + a.size());
  for (int i : out)
    if (i < 0 || i >= bound) throw std::invalid_argument(std::string(name) + ": out of range");
  return out;
}

// A method from its Python HOPMethod attributes (p, q, g, pp, D, L, M, C_y_pair, C_sel,
// C_a) and the shift matrix's binomial table.
EngineMethod method_of(const py::object& m, const Arr& binom) {
  EngineMethod e;
  e.p = m.attr("p").cast<int>();
  e.q = m.attr("q").cast<int>();
  e.g = m.attr("g").cast<int>();
  e.pp = m.attr("pp").cast<int>();
  e.D = m.attr("D").cast<int>();
  const Arr L = m.attr("L").cast<Arr>();
  check_shape(L, {e.q, -1}, "L");
  e.K = static_cast<int>(L.shape(1));
  const Arr M = m.attr("M").cast<Arr>(), Cy = m.attr("C_y_pair").cast<Arr>(),
            Cs = m.attr("C_sel").cast<Arr>(), Ca = m.attr("C_a").cast<Arr>();
  check_shape(M, {e.q, e.q + 1}, "M");
  check_shape(Cy, {e.K, e.q, e.q}, "C_y_pair");
  check_shape(Cs, {e.K, e.q, e.q}, "C_sel");
  check_shape(Ca, {e.K, e.q, e.q}, "C_a");
  check_shape(binom, {e.D + 1, e.D + 1}, "binom");
  e.L = to_vec(L);
  e.M = to_vec(M);
  e.Cy = to_vec(Cy);
  e.Csel = to_vec(Cs);
  e.Ca = to_vec(Ca);
  e.binom = to_vec(binom);
  return e;
}

// The work counters under their Python names (Trajectory.info, StepBatch.COUNTERS).
struct CounterField {
  const char* name;
  long EngineCounters::*member;
};
const CounterField kCounterFields[] = {
    {"steps", &EngineCounters::steps},
    {"split_steps", &EngineCounters::substeps},
    {"rejected_steps", &EngineCounters::rejected},
    {"residual_evaluations", &EngineCounters::nfev},
    {"jacobian_evaluations", &EngineCounters::njev},
    {"lu_decompositions", &EngineCounters::nlu},
    {"newton_iterations", &EngineCounters::nnewton},
    {"failed_solves", &EngineCounters::nfailed},
    {"restarts", &EngineCounters::restarts},
    {"tail_rejections", &EngineCounters::tail_rejected},
};

py::dict counters_dict(const EngineCounters& c) {
  py::dict d;
  for (const auto& field : kCounterFields) d[field.name] = c.*(field.member);
  d["kernel_seconds"] = c.t_kernel;
  d["estimate_seconds"] = c.t_estimate;
  return d;
}

Arr array_of(const std::vector<double>& v, std::vector<py::ssize_t> shape) {
  Arr a(shape);
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

// The engine's per-step callback for a Python callable f(t, h, order) -> (order + 1, nv)
// (dynamic_predictor.predictor.inputs.StepSeries), called with the GIL; empty for None.
StepCallback python_callback(const py::object& obj, int nv) {
  if (obj.is_none()) return {};
  py::function f = obj.cast<py::function>();
  return [f, nv](double t, double hh, int order, double* out, std::string& msg) {
    py::gil_scoped_acquire gil;
    try {
      Arr res = f(t, hh, order).cast<Arr>();
      if (res.ndim() != 2 || res.shape(0) != order + 1 || res.shape(1) != nv) {
        msg = "the input callable's coefficients have the wrong shape";
        return false;
      }
      std::copy(res.data(), res.data() + res.size(), out);
      return true;
    } catch (py::error_already_set& exc) {
      msg = exc.what();
      return false;
    }
  };
}

struct BoundEngine {
  std::unique_ptr<Engine> core;
  std::unique_ptr<std::mutex> lock = std::make_unique<std::mutex>();
  int nq = 0;
};

// The engine's constants from the Python side's dict (dynamic_predictor/predictor/engine.py);
// a key left out keeps engine.hpp's default.
EngineConstants constants_of(const py::dict& constants) {
  EngineConstants c;
  auto geti = [&](const char* k, int& v) {
    if (constants.contains(k)) v = constants[k].cast<int>();
  };
  auto getd = [&](const char* k, double& v) {
    if (constants.contains(k)) v = constants[k].cast<double>();
  };
  geti("max_iter", c.max_iter);
  getd("max_rate", c.max_rate);
  getd("first_update_factor", c.first_update_factor);
  geti("carried_rate_steps", c.carried_rate_steps);
  geti("full_iter_factor", c.full_iter_factor);
  getd("recompute_rate", c.recompute_rate);
  getd("newton_local_fraction", c.newton_local_fraction);
  getd("newton_rounding", c.newton_rounding);
  geti("lu_key_digits", c.lu_key_digits);
  getd("safety", c.safety);
  getd("min_factor", c.min_factor);
  getd("max_factor", c.max_factor);
  getd("keep_band", c.keep_band);
  getd("newton_fail_factor", c.newton_fail_factor);
  geti("max_sub_levels", c.max_sub_levels);
  getd("break_merge", c.break_merge);
  getd("t_end_tol", c.t_end_tol);
  getd("tail_ratio", c.tail_ratio);
  getd("tail_floor", c.tail_floor);
  getd("partials_drift", c.partials_drift);
  getd("estimate_floor", c.estimate_floor);
  if (c.lu_key_digits < 1 || c.lu_key_digits > 17)
    throw std::invalid_argument("lu_key_digits must be in [1, 17]");
  return c;
}

// The chart layout (chart_map.hpp) from the model's index arrays, checked.
ChartLayout layout_of(int nq, int nv, bool floating, const IdxArr& lin_q, const IdxArr& lin_v,
                      const IdxArr& cont_q, const IdxArr& cont_v, const IdxArr& act) {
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
  return L;
}

BoundEngine make_engine(int nv, const py::object& base, const Arr& base_binom,
                        const py::object& comp, const Arr& comp_binom, const py::dict& constants,
                        int nq, bool floating, const IdxArr& lin_q, const IdxArr& lin_v,
                        const IdxArr& cont_q, const IdxArr& cont_v, const IdxArr& act) {
  BoundEngine e;
  e.nq = nq;
  e.core = std::make_unique<Engine>(
      nv, method_of(base, base_binom), method_of(comp, comp_binom), constants_of(constants),
      layout_of(nq, nv, floating, lin_q, lin_v, cont_q, cont_v, act));
  return e;
}

// The input pieces of a request (dynamic_predictor.predictor.inputs.InputPieces), checked
// against the model's nv: m pieces of `rows` polynomial rows. The arrays must outlive the
// request (they are the caller's arguments).
InputPieces pieces_of(int nv, const Arr& breaks, const Arr& B, const Arr& A,
                      const Arr& stiffness, const Arr& damping, const Arr& kp, const Arr& kd) {
  check_shape(breaks, {-1}, "breaks");
  const py::ssize_t m = breaks.shape(0) - 1;
  if (m < 1) throw std::invalid_argument("breaks: need at least two");
  check_shape(B, {m, -1, nv}, "B");
  const py::ssize_t rows = B.shape(1);
  check_shape(A, {m, rows, nv}, "A");
  for (const Arr* a : {&stiffness, &damping, &kp, &kd}) check_shape(*a, {m, nv}, "gains");
  InputPieces in;
  in.m = static_cast<int>(m);
  in.rows = static_cast<int>(rows);
  in.breaks = breaks.data();
  in.B = B.data();
  in.A = A.data();
  in.stiffness = stiffness.data();
  in.damping = damping.data();
  in.kp = kp.data();
  in.kd = kd.data();
  return in;
}

// Run `f` with the GIL released and the engine and kernel locked (one prediction at a time
// on each; other Python threads go on).
template <class F>
auto unlocked(BoundEngine& e, BoundKernel& k, F&& f) {
  py::gil_scoped_release rel;
  std::lock_guard<std::mutex> g1(*e.lock);
  std::lock_guard<std::mutex> g2(*k.lock);
  return f();
}

py::object step_map(BoundEngine& e, BoundKernel& k, const Arr& q0, const Arr& v0, double h,
                    double rtol, double atol, double newton_tol, const Arr& breaks,
                    const Arr& B, const Arr& A, const Arr& stiffness, const Arr& damping,
                    const Arr& kp, const Arr& kd) {
  const int nv = e.core->n();
  check_shape(q0, {e.nq}, "q0");
  check_shape(v0, {nv}, "v0");
  PredictRequest r;
  r.in = pieces_of(nv, breaks, B, A, stiffness, damping, kp, kd);
  r.q0 = q0.data();
  r.v0 = v0.data();
  r.t0 = breaks.data()[0];
  r.t_end = r.t0 + h;
  r.h = h;
  r.rtol = rtol;
  r.atol = atol;
  r.newton_tol = newton_tol;
  const std::vector<double> phi = unlocked(e, k, [&] { return e.core->step_map(*k.core, r); });
  if (phi.empty()) return py::none();
  return array_of(phi, {2 * nv, 2 * nv});
}

py::dict feedforward(BoundEngine& e, BoundKernel& k, const Arr& q0, const Arr& v0,
                     const Arr& q_target, const Arr& v_target, double t0, double dt, int n_sub,
                     const Arr& breaks, const Arr& B, const Arr& A, const Arr& stiffness,
                     const Arr& damping, const Arr& kp, const Arr& kd, const py::object& extra,
                     int max_iter, double tol, double divergence) {
  const int nv = e.core->n();
  check_shape(q0, {e.nq}, "q0");
  check_shape(v0, {nv}, "v0");
  const py::ssize_t na = q_target.size();
  check_shape(q_target, {na}, "q_target");
  check_shape(v_target, {na}, "v_target");
  FeedforwardRequest r;
  r.in = pieces_of(nv, breaks, B, A, stiffness, damping, kp, kd);
  r.q0 = q0.data();
  r.v0 = v0.data();
  r.q_target = q_target.data();
  r.v_target = v_target.data();
  r.t0 = t0;
  r.dt = dt;
  r.n_sub = n_sub;
  r.max_iter = max_iter;
  r.tol = tol;
  r.divergence = divergence;
  r.extra = python_callback(extra, nv);
  const FeedforwardResult res =
      unlocked(e, k, [&] { return e.core->feedforward(*k.core, r); });
  py::dict out;
  out["ok"] = res.ok;
  out["message"] = res.message;
  out["c"] = array_of(res.c, {2, na});
  out["mismatch_q"] = array_of(res.mismatch_q, {na});
  out["mismatch_v"] = array_of(res.mismatch_v, {na});
  out["iterations"] = res.iterations;
  out["work"] = counters_dict(res.work);
  return out;
}

py::dict predict_rows(BoundEngine& e, BoundKernel& k, const Arr& Q0, const Arr& V0,
                      const Arr& T0, const Arr& DT, double rtol, double atol, double newton_tol,
                      bool full_newton, const Arr& breaks, const Arr& B, const Arr& A,
                      const Arr& stiffness, const Arr& damping, const Arr& kp, const Arr& kd,
                      double max_error, bool control) {
  const int nv = e.core->n(), nq = e.nq;
  check_shape(T0, {-1}, "t0");
  const py::ssize_t N = T0.shape(0);
  check_shape(Q0, {N, nq}, "q0");
  check_shape(V0, {N, nv}, "v0");
  check_shape(DT, {N}, "dt");
  const InputPieces in = pieces_of(nv, breaks, B, A, stiffness, damping, kp, kd);
  Arr q({N, static_cast<py::ssize_t>(nq)}), v({N, static_cast<py::ssize_t>(nv)}),
      a({N, static_cast<py::ssize_t>(nv)}), tau({N, static_cast<py::ssize_t>(nv)}),
      eq(std::vector<py::ssize_t>{N}), ev(std::vector<py::ssize_t>{N}),
      evec({N, static_cast<py::ssize_t>(2 * nv)}), secs(std::vector<py::ssize_t>{N});
  std::vector<char> ok(N, 0);
  std::vector<std::string> msg(N);
  std::vector<EngineCounters> work(N);
  unlocked(e, k, [&] {
    for (py::ssize_t i = 0; i < N; ++i) {
      const auto t_start = std::chrono::steady_clock::now();
      PredictRequest r;
      r.in = in;
      r.q0 = Q0.data() + i * nq;
      r.v0 = V0.data() + i * nv;
      r.t0 = T0.data()[i];
      r.t_end = r.t0 + DT.data()[i];
      r.h = DT.data()[i];
      r.rtol = rtol;
      r.atol = atol;
      r.newton_tol = newton_tol;
      r.full_newton = full_newton;
      r.max_error = max_error;
      r.control = control;
      r.start_acceleration = false;  // each row reads only its end
      PredictResult res = e.core->predict(*k.core, r);
      ok[i] = res.ok;
      msg[i] = res.message;
      work[i] = res.work;
      const std::size_t last = res.t.size() - 1;
      if (res.ok) {
        std::copy(res.q.begin() + last * nq, res.q.end(), q.mutable_data() + i * nq);
        std::copy(res.v.begin() + last * nv, res.v.end(), v.mutable_data() + i * nv);
        std::copy(res.a.begin() + last * nv, res.a.end(), a.mutable_data() + i * nv);
        std::copy(res.tau.begin() + last * nv, res.tau.end(), tau.mutable_data() + i * nv);
        eq.mutable_data()[i] = res.err_q[last];
        ev.mutable_data()[i] = res.err_v[last];
        std::copy(res.e_end.begin(), res.e_end.end(), evec.mutable_data() + i * 2 * nv);
      }
      const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t_start;
      secs.mutable_data()[i] = dt.count();
    }
    return 0;
  });
  py::dict out;
  py::list messages;
  std::vector<py::ssize_t> shape{N};
  py::array_t<bool> okv(shape);
  for (py::ssize_t i = 0; i < N; ++i) {
    okv.mutable_data()[i] = ok[i] != 0;
    messages.append(msg[i]);
  }
  out["ok"] = okv;
  out["message"] = messages;
  out["q"] = q;
  out["v"] = v;
  out["a"] = a;
  out["tau"] = tau;
  out["error_q"] = eq;
  out["error_v"] = ev;
  out["error_vector"] = evec;
  out["seconds"] = secs;
  for (const auto& field : kCounterFields) {
    py::array_t<long> col(shape);
    for (py::ssize_t i = 0; i < N; ++i) col.mutable_data()[i] = work[i].*(field.member);
    out[field.name] = col;
  }
  return out;
}

py::dict result_dict(const PredictResult& res, int nq, int nv) {
  const py::ssize_t no = static_cast<py::ssize_t>(res.t.size());
  const py::ssize_t ns = static_cast<py::ssize_t>(res.s_t0.size());
  py::dict out;
  out["ok"] = res.ok;
  out["message"] = res.message;
  out["t"] = array_of(res.t, {no});
  out["q"] = array_of(res.q, {no, nq});
  out["v"] = array_of(res.v, {no, nv});
  out["a"] = array_of(res.a, {no, nv});
  out["tau"] = array_of(res.tau, {no, nv});
  out["error_q"] = array_of(res.err_q, {no});
  out["error_v"] = array_of(res.err_v, {no});
  out["step_t0"] = array_of(res.s_t0, {ns});
  out["step_h"] = array_of(res.s_h, {ns});
  out["step_centre"] = array_of(res.s_qc, {ns, nq});
  out["step_coeffs"] = array_of(res.s_coeffs, {ns, res.coeff_rows, 2 * nv});
  out["step_error0"] = array_of(res.s_err0, {ns, 2 * nv});
  out["step_local_error"] = array_of(res.s_lerr, {ns, res.lerr_rows, 2 * nv});
  out["error_end"] = array_of(res.e_end, {2 * nv});
  out["max_error_norm"] = res.max_err_norm;
  out["max_root_distance"] = res.max_root_distance;
  out["work"] = counters_dict(res.work);
  return out;
}

py::dict predict(BoundEngine& e, BoundKernel& k, const Arr& q0, const Arr& v0, double t0,
                 double t_end, bool adaptive, double h, double max_step, double rtol,
                 double atol, double newton_tol, bool full_newton, const Arr& breaks,
                 const Arr& B, const Arr& A, const Arr& stiffness, const Arr& damping,
                 const Arr& kp, const Arr& kd, const py::object& extra, long max_steps,
                 bool accelerations, const std::optional<Arr>& error0, bool dense,
                 double max_error, bool control, bool start_acceleration) {
  const int nv = e.core->n();
  if (k.core->nv() != nv) throw std::invalid_argument("kernel nv mismatch");
  check_shape(q0, {e.nq}, "q0");
  check_shape(v0, {nv}, "v0");
  PredictRequest r;
  r.in = pieces_of(nv, breaks, B, A, stiffness, damping, kp, kd);
  r.q0 = q0.data();
  r.v0 = v0.data();
  r.t0 = t0;
  r.t_end = t_end;
  r.adaptive = adaptive;
  r.h = h;
  r.max_step = max_step;
  r.rtol = rtol;
  r.atol = atol;
  r.newton_tol = newton_tol;
  r.full_newton = full_newton;
  r.max_steps = max_steps;
  r.accelerations = accelerations;
  r.start_acceleration = start_acceleration;
  r.dense = dense;
  r.max_error = max_error;
  r.control = control;
  if (error0) {
    check_shape(*error0, {2 * nv}, "error0");
    r.e0 = error0->data();
  }
  r.extra = python_callback(extra, nv);
  const PredictResult res = unlocked(e, k, [&] { return e.core->predict(*k.core, r); });
  return result_dict(res, e.nq, nv);
}

}  // namespace

void register_engine(py::module_& m) {
  py::class_<BoundEngine>(m, "Engine", "The prediction engine (kernel/engine.hpp).")
      .def(py::init(&make_engine), py::arg("nv"), py::arg("base"), py::arg("base_binom"),
           py::arg("companion"), py::arg("companion_binom"), py::arg("constants"),
           py::arg("nq"), py::arg("floating_base"), py::arg("lin_q"), py::arg("lin_v"),
           py::arg("cont_q"), py::arg("cont_v"), py::arg("act"))
      .def_property_readonly("nv", [](const BoundEngine& e) { return e.core->n(); })
      .def_property_readonly("counters",
                             [](const BoundEngine& e) { return counters_dict(e.core->totals()); })
      .def_property_readonly("lu_cache_size",
                             [](const BoundEngine& e) { return e.core->lu_cache_size(); })
      .def("clear_lu_cache",
           [](BoundEngine& e) {
             std::lock_guard<std::mutex> guard(*e.lock);
             e.core->clear_lu_cache();
           })
      .def("step_map", &step_map,
           "The linearised map of one step (chart of its start) or None; for tests.")
      .def("feedforward", &feedforward,
           "The feed-forward torque c0 + c1 (t - t0) reaching the target (see engine.hpp).")
      .def("predict_rows", &predict_rows,
           "One fixed step of DT[i] from each row (Q0[i], V0[i]) at T0[i] on shared input "
           "pieces; per-row end states, error estimates, messages and work (GIL released).")
      .def("predict", &predict, py::arg("kernel"), py::arg("q0"), py::arg("v0"),
           py::arg("t0"), py::arg("t_end"), py::arg("adaptive"), py::arg("h"),
           py::arg("max_step"), py::arg("rtol"), py::arg("atol"), py::arg("newton_tol"),
           py::arg("full_newton"), py::arg("breaks"), py::arg("B"), py::arg("A"),
           py::arg("stiffness"), py::arg("damping"), py::arg("kp"), py::arg("kd"),
           py::arg("extra"), py::arg("max_steps"), py::arg("accelerations"),
           py::arg("error0") = py::none(), py::arg("dense") = false,
           py::arg("max_error") = std::numeric_limits<double>::infinity(),
           py::arg("control") = true, py::arg("start_acceleration") = true,
           "Predict from (q0, v0) over [t0, t_end]; see dynamic_predictor/predictor/engine.py.");
}

}  // namespace dp_kernel
