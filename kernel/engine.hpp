// SPDX-License-Identifier: Apache-2.0
//
// The prediction engine: Hermite-Obreshkov-Pade (HOP) steps of the robot residual
// (patent US 9,260,147) with a local error estimate for every step, a global estimate of the
// prediction's error at every output time, fixed output grids with error-controlled sub-steps
// and adaptive steps, inputs given as piecewise polynomials, all in C++ (the GIL released).
//
// Step (size h, chart centred on the step-start configuration, so the start position is 0):
//   free parameters x = V[p-g+1..D] (q rows of nv; velocity coefficients, scaled by h^k),
//   Y[p-g+1..D] = h M V[p-g..D]           pairing, Eqs. 36/39 (M from core/hermite.py),
//   A[m] = (m+1) V[m+1] / h,
//   E = RNEA(q0 + Y, V, A) + stiffness q + damping v - B   (Taylor coefficients, kernel),
//   phi = L (E h^k) = 0                     end conditions, Eq. 41 (L from core/hermite.py),
// solved by simplified Newton (Eq. 42) with the exact Jacobian of the kernel's partial series
// (Appendix I), factorisations cached by step size.
//
// Local error. The same start data solved by the companion method (p+1, q+1, g+1) -- same
// number of start rows p - g, two more orders, A- and L-stable when the base is (q - p is
// kept) -- by one simplified-Newton iteration from the base solution; the difference of the
// two polynomials (end state and interior) estimates the base step's local error, including
// what the truncation of the base residual series at N drops (the companion's series is
// longer by two orders). On stiff components both methods damp what they do not resolve,
// and the difference stays of the size of the unresolved part, so a step that misses an
// oscillation is not accepted as accurate (measured on the linear oscillator in the tests).
//
// Global error. e_{k+1} = Phi_k e_k + l_k, Phi_k the step's linearised map (start state ->
// end state) from the implicit-function theorem on phi(x, y0) = 0:
//   dx = -J^{-1} (dphi/dy0) e_k,   Phi_k e_k = dy_end/dy0 e_k + dy_end/dx dx,
// with J's cached factorisation and dphi/dy0 from the same partial series; carried across
// every re-centring of the chart (chart_map.hpp). Signed vectors: they track the actual
// error's sign and phase (their zero crossings fall near the actual error's).
//
// Sources: engine.cpp (set-up, the step, Newton, start data, outputs, the control loop),
// engine_estimate.cpp (the companion solve, start-state sensitivities, propagation,
// re-centring, the step map), engine_feedforward.cpp, engine_util.hpp (small helpers).
//
// References:
//   P. Milenkovic, US patent 9,260,147 (2016), Eqs. 16-18, 36, 39, 41, 42; Appendix I.
//   E. Hairer, G. Wanner, Solving Ordinary Differential Equations II, 2nd ed., Springer 1996,
//   Sec. IV.8 (simplified Newton, step-size control).
//   E. Hairer, S. P. Norsett, G. Wanner, Solving Ordinary Differential Equations I, 2nd ed.,
//   Springer 1993, Sec. II.4 (error estimation, step-size selection).
#pragma once

#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "chart_map.hpp"
#include "dense_lu.hpp"
#include "taylor_rnea.hpp"

namespace dp_kernel {

/// Constant algebra of one HOP configuration (copied from the Python HOPMethod).
struct EngineMethod {
  int p = 0, q = 1, g = 0;
  int pp = 0;                 ///< p - g: highest fixed coefficient row
  int D = 1;                  ///< p - g + q: polynomial degree
  int K = 0;                  ///< residual series coefficients (N + 1)
  std::vector<double> L;      ///< (q, K) end-condition matrix
  std::vector<double> M;      ///< (q, q + 1) pairing matrix
  std::vector<double> Cy;     ///< (K, q, q) C_y_pair
  std::vector<double> Csel;   ///< (K, q, q) C_sel
  std::vector<double> Ca;     ///< (K, q, q) C_a
  std::vector<double> binom;  ///< (D + 1, D + 1): binom[j, k] = C(k, j)
};

/// Newton and step-control constants (named and documented in Python, copied here).
struct EngineConstants {
  int max_iter = 7;                  ///< Newton iterations of a simplified solve
  double max_rate = 0.9;             ///< a contraction rate above this is divergence
  double first_update_factor = 1e-3;  ///< converged at once below this x tol
  int carried_rate_steps = 8;        ///< a simplified solve's rate serves this many steps
  int full_iter_factor = 2;          ///< exact Newton's iteration limit factor
  double recompute_rate = 1e-3;      ///< drop a cached factorisation above this rate
  double newton_local_fraction = 0.1;  ///< Newton's tolerance at most this x the local error
  double newton_rounding = 1e-12;      ///< ... and not below this / rtol (scaled units)
  int lu_key_digits = 12;            ///< cache key: h to this many significant digits
  double safety = 0.9;               ///< step-size controller safety factor
  double min_factor = 0.2;           ///< smallest step decrease after a rejection
  double max_factor = 5.0;           ///< largest step increase
  double keep_band = 1.2;            ///< a proposed increase below this keeps h (LU reuse)
  double newton_fail_factor = 0.5;   ///< step decrease after a failed Newton solve
  int max_sub_levels = 6;            ///< fixed steps: at most 2**this sub-steps
  double break_merge = 1e-12;        ///< breaks closer than this (s, relative) merge
  double t_end_tol = 1e-12;          ///< done within this x max(1, |t_end|) of t_end
  double tail_ratio = 0.5;           ///< tail test: last / previous series coefficient
  double tail_floor = 1e-8;          ///< ... when the last is above this x the largest
  double partials_drift = 0.02;      ///< renew the kept partials after this much motion
  double estimate_floor = 0.1;       ///< reported error >= this x its largest value so far
};

/// Inputs over the prediction as polynomial pieces on [breaks[i], breaks[i+1]), coefficients
/// in powers of (t - breaks[i]) (the Python side merges torque and command breaks).
struct InputPieces {
  int m = 0;                       ///< pieces
  int rows = 1;                    ///< polynomial coefficients per piece (degree + 1)
  const double* breaks = nullptr;  ///< (m + 1)
  const double* B = nullptr;       ///< (m, rows, nv) state-independent torque of E
  const double* A = nullptr;       ///< (m, rows, nv) its applied part (springs excluded)
  const double* stiffness = nullptr;  ///< (m, nv) k + kp
  const double* damping = nullptr;    ///< (m, nv) d + kd
  const double* kp = nullptr;         ///< (m, nv) actuator gains (applied torque output)
  const double* kd = nullptr;         ///< (m, nv)
};

/// Extra inputs of one step that only Python can evaluate (a torque callable): Taylor
/// coefficients (order + 1 rows, nv) over [t, t + h] added to B and to the applied torque.
/// Returns false (with a message) when the callable failed.
using StepCallback =
    std::function<bool(double t, double h, int order, double* B_extra, std::string& msg)>;

struct PredictRequest {
  const double* q0 = nullptr;  ///< Pinocchio configuration (nq)
  const double* v0 = nullptr;  ///< Pinocchio velocity (nv)
  double t0 = 0.0, t_end = 0.0;
  bool adaptive = false;
  double h = 0.0;          ///< fixed: output step; adaptive: first step (<= 0: heuristic)
  double max_step = 0.0;   ///< adaptive: largest step (<= 0: none)
  double rtol = 1e-8, atol = 1e-10;
  double newton_tol = 1e-3;  ///< Newton's convergence tolerance (scaled units)
  bool full_newton = false;
  InputPieces in;
  StepCallback extra;      ///< empty: none
  long max_steps = 1000000;
  bool accelerations = true;  ///< ABA accelerations at the outputs
  bool start_acceleration = true;  ///< ... including the start (a one-step prediction: no)
  const double* e0 = nullptr; ///< global error at the start (2nv, chart at q0) or nullptr: 0
  bool dense = false;         ///< the error test also at each step's mid-point (dense output)
  /// largest estimated position error (max-norm, rad or m) of an output: the prediction stops,
  /// not ok, before an output whose estimate exceeds it
  double max_error = std::numeric_limits<double>::infinity();
  /// fixed steps: sub-steps and the accuracy test (false: plain steps of h, estimate reported)
  bool control = true;
};

/// Work counters (names as in Trajectory.info).
struct EngineCounters {
  long steps = 0;            ///< accepted (sub-)steps
  long substeps = 0;         ///< fixed mode: grid steps taken as more than one sub-step
  long rejected = 0;         ///< attempts rejected by the error test or a failed solve
  long nfev = 0, njev = 0, nlu = 0, nnewton = 0, nfailed = 0;
  long restarts = 0;         ///< steps that began at an input break
  long tail_rejected = 0;    ///< attempts whose residual series failed the tail test
  double t_kernel = 0.0;     ///< seconds inside the kernel
  /// seconds of the error estimate's own work: the companion's residual, Newton matrix and
  /// iteration, the start sensitivities and the propagation (not the partial series' two
  /// orders past the base's, taken in the same kernel call as the base's)
  double t_estimate = 0.0;
  void add(const EngineCounters& o);
};

struct PredictResult {
  bool ok = false;
  std::string message;
  // output points (fixed: the grid; adaptive: the step ends), t0 first
  std::vector<double> t, q, v, a, tau, err_q, err_v;
  // accepted steps (dense output): start, size, chart centre (nq), polynomial (D+1, 2nv)
  // scaled [Y | V], global error at the start (2nv, signed, chart of the step), local error
  // polynomial (D+2, 2nv): base minus companion, scaled like the coefficients
  std::vector<double> s_t0, s_h, s_qc, s_coeffs, s_err0, s_lerr;
  std::vector<double> e_end;  ///< global error (2nv, signed) at the last output
  int coeff_rows = 0, lerr_rows = 0;
  EngineCounters work;
  double max_err_norm = 0.0;  ///< largest accepted local error norm (1 = tolerance)
  double max_root_distance = 0.0;  ///< largest accepted root-to-guess distance (Newton scale)
};

/// The feed-forward problem (patent claim 1): from (q0, v0), `n_sub` multi-integral steps of
/// dt / n_sub jointly with a linear torque c0 + c1 (t - t0) on the actuated joints, so that
/// the actuated joints reach (q_target, v_target) at t0 + dt. The inputs (`in`) act on top.
struct FeedforwardRequest {
  const double* q0 = nullptr;        ///< Pinocchio configuration (nq)
  const double* v0 = nullptr;        ///< Pinocchio velocity (nv)
  const double* q_target = nullptr;  ///< actuated joints' coordinates at t0 + dt (na)
  const double* v_target = nullptr;  ///< and velocities (na)
  double t0 = 0.0, dt = 0.0;
  int n_sub = 1;
  InputPieces in;
  int max_iter = 12;                 ///< Newton iterations
  double tol = 1e-10;                ///< converged when max |dz| / (1 + |z|) is below this
  double divergence = 1e3;           ///< an update this many times the last is divergence
  double refresh_rate = 0.5;         ///< a slower contraction re-evaluates the Jacobian
  StepCallback extra;                ///< callable inputs (as PredictRequest::extra)
};

struct FeedforwardResult {
  bool ok = false;
  std::string message;
  std::vector<double> c;             ///< (2, na): c0, c1
  std::vector<double> mismatch_q, mismatch_v;  ///< predicted end minus target (na)
  int iterations = 0;
  EngineCounters work;
};

/// The prediction engine (see the file comment). One instance per predictor configuration;
/// keeps the factorisations by step size between calls. Not thread-safe.
class Engine {
 public:
  Engine(int nv, EngineMethod base, EngineMethod companion, EngineConstants constants,
         ChartLayout layout);

  PredictResult predict(TaylorRnea& core, const PredictRequest& req);

  /// The linearised map (2nv, 2nv) of one accepted step of size req.h from (q0, v0) in the
  /// chart of its start (what the global error propagation applies); for tests against
  /// finite differences. Empty when the step failed.
  std::vector<double> step_map(TaylorRnea& core, const PredictRequest& req);

  /// Solve the feed-forward problem (the base method must be multi-integral, g = p). The
  /// partial series and factorisations kept for predictions are left as they were.
  FeedforwardResult feedforward(TaylorRnea& core, const FeedforwardRequest& req);

  const EngineCounters& totals() const { return totals_; }
  int lu_cache_size() const { return static_cast<int>(cache_.size()); }
  void clear_lu_cache() {
    cache_.clear();
    have_partials_ = false;
  }
  int n() const { return n_; }
  const EngineMethod& base() const { return base_.m; }
  const EngineMethod& companion() const { return comp_.m; }

 private:
  // The factorisations of one step size, and the base step's start-state sensitivities for
  // the global error (T = dphi/d(x0, v0), Ex = d(y_end)/d(x0, v0) through the start rows).
  struct Factors {
    double key = 0.0;
    DenseLu base, comp;
    std::vector<double> T;   // (q nv, 2 nv)
    std::vector<double> Ex;  // (2 nv, 2 nv)
    double rate = 0.0;       // contraction rate last measured with this factorisation
    int rate_age = -1;       // simplified solves since (-1: none measured)
  };
  // Buffers of one method.
  struct Stage {
    EngineMethod m;
    int nu = 0;
    std::vector<double> Y, V, A, X, Vs, E, phi, x, dx, w;
    std::vector<double> J;
    void resize(int n);
  };
  struct Newton {
    bool converged = false;
    int n_iter = 0;
    double rate = 0.0;
    std::string message;
  };
  // One attempted step from the current state.
  struct Attempt {
    bool solved = false;
    std::string message;
    double err_norm = 0.0;
    bool tail = false;          // the residual series failed the tail test
    double root_distance = 0.0;  // scaled rms distance of the Newton root from the guess
    std::vector<double> y_end;  // (2 nv) chart state at the end
    std::vector<double> l_end;  // (2 nv) local error at the end
  };

  void set_step(double h);
  void step_inputs(const PredictRequest& req, int piece, double t, double h, int rows);
  void build(Stage& s, const double* x);
  void evaluate(Stage& s, const double* x, bool partials, EngineCounters& w,
                int partial_rows = 0);
  void feedforward_system(const FeedforwardRequest& req, const std::vector<double>& z,
                          bool jacobian, std::vector<double>& F, std::vector<double>& J,
                          std::vector<double>& y_end, EngineCounters& w);
  void assemble_jacobian(Stage& s);
  void assemble_start_sensitivities(Factors& f);
  void reset_prediction();
  Newton newton(Stage& s, const DenseLu* lu, bool full, int max_iter, double tol,
                EngineCounters& w);
  bool solve_base(const PredictRequest& req, EngineCounters& w, std::string& msg);
  void estimate(const PredictRequest& req, Attempt& at, EngineCounters& w);
  bool inverse_start(EngineCounters& w, std::string& msg);
  void first_guess(EngineCounters& w);
  void continue_start(double h_old, double h_new);
  Attempt attempt(const PredictRequest& req, int piece, double t, double h, bool at_break,
                  EngineCounters& w);
  void accept(const Attempt& at, double t, double h, PredictResult& out);
  void propagate(std::vector<double>& e);
  void recentre(const double* x_end, const double* v_end, std::vector<double>& e);
  void output(const PredictRequest& req, int piece, double t, PredictResult& out,
              EngineCounters& w);
  Factors* find(double key);
  Factors* refresh(double key);

  int n_, nq_, P_;
  ChartLayout layout_;
  EngineConstants c_;
  Stage base_, comp_;
  std::vector<std::unique_ptr<Factors>> cache_;
  std::vector<std::unique_ptr<Factors>> stale_;  // dropped from the cache, still in use
  EngineCounters totals_;

  // per-call
  TaylorRnea* core_ = nullptr;
  std::vector<double> qc_, vc_;        // chart centre (Pinocchio q) and velocity there
  std::vector<double> theta0_;
  std::vector<double> e_;              // global error (2 nv), chart of the current centre
  double max_eq_ = 0.0, max_ev_ = 0.0; // largest reported magnitudes of this prediction
  double lost_eq_ = 0.0;                // estimate of the output refused for max_error (0: none)
  // per-step
  double h_ = 0.0;
  std::vector<double> hp_, inv_hp_, inv_k_;
  std::vector<double> Bk_, ks_, ds_;   // step inputs: B (Kc, nv), stiffness, damping
  std::vector<double> dB_;             // jump of B at an input break (Kc, nv)
  bool jump_ = false;                  // the current step starts at a jump of B
  int prev_piece_ = -1;                // input piece of the last accepted step
  int cur_piece_ = -1;                 // ... of the current attempt
  std::vector<double> Yf_, Vf_;        // start data (pp + 1, nv)
  std::vector<double> guess_;          // base free parameters' first iterate
  // What Newton added to the continued guess (the guess's systematic error), of the last
  // accepted step (sys_) and of the current attempt (sys_new_); it extrapolates into the
  // next continued step of the same size.
  std::vector<double> sys_, sys_new_;
  double sys_h_ = 0.0;                 // step size sys_ was measured at (0: none)
  bool sys_added_ = false;             // the current guess includes sys_
  bool attempt_cont_ = false;          // the current guess is a continued one
  bool attempt_rho1_ = false;          // ... continued from a step of the same size
  bool input_jump_ = false;            // the inputs jump at the current attempt's start
  bool jump_applied_ = false;          // ... and the guess got the linear response to it
  bool fresh_here_ = false;            // the current attempt took fresh partials
  bool have_prev_ = false;             // the last accepted step continues into this one
  double h_prev_ = 0.0;
  std::vector<double> Vprev_;          // last accepted base V (D + 1, nv)
  std::vector<double> xend_prev_;      // its end position in its own chart (nv)
  std::vector<double> Dq_, Dv_, Ma_;   // partial series (Kc, nv, nv)
  std::vector<double> scale_;          // Newton's unknown scale (q nv)
  Factors* cur_ = nullptr;             // factorisations used by the current step
  bool have_partials_ = false;         // Dq_, Dv_, Ma_ hold a partial series of this model
  bool partials_fresh_ = false;        // ... not marked stale by a slow Newton solve
  double drift_ = 0.0;                 // motion (rad or m, max-norm) since they were taken
  double req_rtol_ = 0.0;              // rtol of the current request (Newton's scale)
  double t_estimate_ = 0.0;             // seconds of the estimate in this prediction
  double last_err_norm_ = 1.0;          // local error norm of the last accepted step
  double newton_tol_used_ = 0.0;        // Newton's tolerance in the last base solve
  double root_distance_ = 0.0;          // of the last base solve (see Attempt)
  std::vector<double> lpoly_;          // local error polynomial of the last attempt
  std::vector<double> extra_;          // the callback's B of the current step (Kc, nv)
  std::vector<double> extra_end_;      // its value at the end of the last accepted step
  std::vector<double> tmp_;
};

}  // namespace dp_kernel
