// The compiled kernels of the tick: the arithmetic stages of qp.py, compiled with Eigen.
// Each mirrors one Python function, which stays the reference (qp.py, safety.py; test_kernels.py):
//   joint_acceleration_bounds  qp.joint_acceleration_bounds
//   qp_data_valid              qp.invalid_data's test (the reasons stay in Python)
//   assemble                   qp._Formulation.assemble (cost, whitening, constraint matrix, bounds)
//   verify                     qp.verify (the excesses of a torque against the tick's rows)
//   point_pairs                safety.point_pairs (points mode: every pair's telemetry and energy row)
//   arm_stage                  safety.arm_stage (whole arm: the values of the pairs within d_max, which get rows)
//   daqp_signed                qp.daqp_signed (the signed QP by DAQP: bounds, assemble, solve, τ, verify)
//   estimate_tracks            tracks.estimate_tracks (every track's estimate at one time)
//   observer_step              momentum_observer.observer_step (the momentum observer's discrete step)
//   cartesian_energy           dynamics.cartesian_energy (K points' kinetic energy toward the worst direction)
//   conservative_rows          safety.cartesian_energy_row_arrays (the conservative rows of K points)
// NaN propagates through min/max as in numpy, so a NaN input gives the same answer in both.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>

#include <Eigen/Dense>
#include <algorithm>
#include <vector>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>

extern "C" {
#include "api.h"   // DAQP (src/daqp, MIT), the same release as the daqp wheel qp.py calls
}

namespace py = pybind11;

using Vec = Eigen::VectorXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using BoolVec = Eigen::Array<bool, Eigen::Dynamic, 1>;
using IndexVec = Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1>;
using CVec = Eigen::Ref<const Vec>;
using CMat = Eigen::Ref<const RowMat>;
using OutVec = Eigen::Ref<Vec>;
using OutMat = Eigen::Ref<RowMat>;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

struct NotPositiveDefinite : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// numpy's minimum/maximum: NaN if either is NaN
inline double nmin(double a, double b) { return (std::isnan(a) || std::isnan(b)) ? kNaN : (a < b ? a : b); }
inline double nmax(double a, double b) { return (std::isnan(a) || std::isnan(b)) ? kNaN : (a > b ? a : b); }

// a shape mismatch is a ValueError, never a read out of bounds
void require(bool ok, const char* what) {
  if (!ok) throw std::invalid_argument(std::string("tick kernel: ") + what);
}

py::tuple joint_acceleration_bounds(const CVec& q, const CVec& qd, double dt, const CVec& q_lower,
                                    const CVec& q_upper, const CVec& qd_limit, const CVec& a) {
  const Eigen::Index n = q.size();
  require(qd.size() == n && q_lower.size() == n && q_upper.size() == n && qd_limit.size() == n && a.size() == n,
          "joint_acceleration_bounds: every vector needs one entry per joint");
  Vec lower(n), upper(n);
  for (Eigen::Index i = 0; i < n; ++i) {
    const double d_up = nmax(q_upper[i] - q[i], 0.0);
    const double d_lo = nmax(q[i] - q_lower[i], 0.0);
    const double v_up = nmin(qd_limit[i], a[i] * (-dt + std::sqrt(dt * dt + 2.0 * d_up / a[i])));
    const double v_lo = nmin(qd_limit[i], a[i] * (-dt + std::sqrt(dt * dt + 2.0 * d_lo / a[i])));
    upper[i] = nmin((v_up - qd[i]) / dt, (q_upper[i] - q[i] - dt * qd[i]) / (dt * dt));
    lower[i] = nmax((-v_lo - qd[i]) / dt, (q_lower[i] - q[i] - dt * qd[i]) / (dt * dt));
    if (lower[i] > upper[i]) {  // the brake-back box (see the Python reference)
      const double v_hi = q[i] > q_upper[i] ? 0.0 : qd_limit[i];
      const double v_lo_ = q[i] < q_lower[i] ? 0.0 : -qd_limit[i];
      upper[i] = (nmax(v_hi, v_lo_) - qd[i]) / dt;
      lower[i] = (nmin(v_lo_, v_hi) - qd[i]) / dt;
    }
  }
  return py::make_tuple(lower, upper);
}

bool qp_data_valid(const CMat& M, const CVec& b, const CMat& J, const CVec& task_bias, const CVec& task_acc,
                   const CVec& qd, const CVec& torque_limit, const CMat& G, const CVec& a, const CVec& lower,
                   const CVec& upper, const CVec& mass, const CVec& E) {
  require(upper.size() == lower.size() && E.size() == mass.size(), "qp_data_valid: mismatched bounds or rows");
  if (!(M.allFinite() && b.allFinite() && J.allFinite() && task_bias.allFinite() && task_acc.allFinite() &&
        qd.allFinite() && torque_limit.allFinite() && G.allFinite() && a.allFinite()))
    return false;
  for (Eigen::Index i = 0; i < lower.size(); ++i)
    if (!(upper[i] - lower[i] >= 0.0)) return false;
  for (Eigen::Index i = 0; i < mass.size(); ++i)
    if (!(mass[i] > 0.0) || std::isnan(E[i])) return false;
  return true;
}

// The whitened QP of one tick into the caller's buffers (qp._Formulation):
// H = JᵀQtJ + εMQrM + w_d I (+ s MM), c_q = −(QtJ)ᵀ(Ẍc − J̇q̇) + εMQr b + w_d K_d q̇ (− w_d posture)
// (+ s M(b − τ_prev)); H = LLᵀ, T = L⁻ᵀ (q̈ = T y), c = Tᵀc_q; A's q̈ columns = [I; M; G] T, row
// r_z pins z; Ad = A's pattern in CSC order; l, u = [q̈ box; −τ' − b, τ' − b; −inf, u_E; 0, 0]
// with τ' = τmax − margin. Returns 0, 1 (H not positive definite) or 2 (non-finite, or l > u).
int assemble(const CMat& M, const CVec& b, const CMat& J, const CVec& task_bias, const CVec& task_acc,
             const CVec& qd, const CVec& w_task, double epsilon, const CVec& w_torque, double damping_weight,
             double damping_gain, py::object posture, double continuity_weight, py::object torque_previous,
             const CVec& joint_lower, const CVec& joint_upper, const CVec& torque_limit, double torque_margin,
             const CMat& G, const CVec& u_energy, OutMat T, OutVec c, OutMat A, OutVec Ad, OutVec l, OutVec u) {
  const Eigen::Index n = b.size(), m = G.rows(), r_tau = n, r_E = 2 * n, r_z = 2 * n + m;
  require(M.rows() == n && M.cols() == n && J.cols() == n && J.rows() == task_bias.size() &&
              J.rows() == task_acc.size() && J.rows() == w_task.size() && qd.size() == n && w_torque.size() == n &&
              joint_lower.size() == n && joint_upper.size() == n && torque_limit.size() == n &&
              (m == 0 || G.cols() == n) && u_energy.size() == m,
          "assemble: inputs of mismatched sizes");
  require(T.rows() == n && T.cols() == n && c.size() == n + 1 && A.rows() == r_z + 1 && A.cols() == n + 1 &&
              Ad.size() == r_z * n + 1 && l.size() == r_z + 1 && u.size() == r_z + 1,
          "assemble: output buffers of the wrong sizes");
  const RowMat QtJ = w_task.asDiagonal() * J;
  const RowMat MQr = M * w_torque.asDiagonal();
  RowMat H = J.transpose() * QtJ + epsilon * (MQr * M);
  H.diagonal().array() += damping_weight;
  Vec cq = -QtJ.transpose() * (task_acc - task_bias) + epsilon * (MQr * b) + damping_weight * damping_gain * qd;
  if (!posture.is_none()) {
    const Vec p = posture.cast<Vec>();
    require(p.size() == n, "assemble: posture acceleration needs one entry per joint");
    cq -= damping_weight * p;
  }
  if (continuity_weight > 0.0 && !torque_previous.is_none()) {
    const Vec tp = torque_previous.cast<Vec>();
    require(tp.size() == n, "assemble: previous torque needs one entry per joint");
    H += continuity_weight * (M * M);
    cq += continuity_weight * (M * (b - tp));
  }
  if (!H.allFinite()) return 1;  // as LAPACK's dpotrf, which stops at a NaN pivot
  Eigen::LLT<Eigen::MatrixXd> llt(H);
  if (llt.info() != Eigen::Success) return 1;
  const Eigen::MatrixXd Li = llt.matrixL().solve(Eigen::MatrixXd::Identity(n, n));
  T = Li.transpose();
  c.setZero();
  c.head(n) = Li * cq;
  A.setZero();
  A.block(0, 0, n, n) = T;
  A.block(r_tau, 0, n, n) = M * T;
  if (m) A.block(r_E, 0, m, n) = G * T;
  A(r_z, n) = 1.0;
  Eigen::Index k = 0;
  for (Eigen::Index j = 0; j < n; ++j)
    for (Eigen::Index i = 0; i < r_z; ++i) Ad[k++] = A(i, j);
  Ad[k] = 1.0;
  l.head(n) = joint_lower;
  u.head(n) = joint_upper;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double tl = torque_limit[i] - torque_margin;
    l[r_tau + i] = -tl - b[i];
    u[r_tau + i] = tl - b[i];
  }
  l.segment(r_E, m).setConstant(-kInf);
  u.segment(r_E, m) = u_energy;
  l[r_z] = u[r_z] = 0.0;
  if (!(Ad.allFinite() && c.allFinite())) return 2;
  for (Eigen::Index i = 0; i <= r_z; ++i)
    if (!(u[i] - l[i] >= 0.0)) return 2;
  return 0;
}

// dynamics.solve_spd's factorisation: refused unless M is finite and positive definite
Eigen::LLT<Eigen::MatrixXd> spd_factor(const CMat& M) {
  Eigen::LLT<Eigen::MatrixXd> llt(M);
  if (!M.allFinite() || llt.info() != Eigen::Success) throw NotPositiveDefinite("matrix not positive definite (Eigen LLT)");
  return llt;
}

py::tuple verify(const CMat& M, const CVec& b, const CVec& joint_lower, const CVec& joint_upper,
                 const CVec& torque_limit, const CVec& tau, const CMat& G, const CVec& a, const CVec& mass,
                 const CVec& E, const Eigen::Ref<const BoolVec>& linear, double dt, bool is_signed) {
  const Eigen::Index n = b.size(), m = G.rows();
  require(M.rows() == n && M.cols() == n && joint_lower.size() == n && joint_upper.size() == n &&
              torque_limit.size() == n && tau.size() == n && (m == 0 || G.cols() == n) && a.size() == m &&
              mass.size() == m && E.size() == m && linear.size() == m,
          "verify: inputs of mismatched sizes");
  const Vec qdd = spd_factor(M).solve(tau - b);
  Vec joint(n);
  for (Eigen::Index i = 0; i < n; ++i)
    joint[i] = nmax(nmax(joint_lower[i] - qdd[i], qdd[i] - joint_upper[i]), 0.0);
  double torque = -kInf;
  for (Eigen::Index i = 0; i < n; ++i) torque = nmax(torque, std::abs(tau[i]) - torque_limit[i]);
  torque = std::isnan(torque) ? torque : (torque > 0.0 ? torque : 0.0);
  const Vec v = a + dt * (G * qdd);
  Vec energy(m);
  for (Eigen::Index i = 0; i < m; ++i) {
    double S = 0.5 * mass[i] * v[i] * v[i];
    if (linear[i] || is_signed) S = std::copysign(S, v[i]);
    const double excess = std::isfinite(E[i]) ? S - E[i] : -kInf;
    energy[i] = nmax(excess, 0.0);
  }
  return py::make_tuple(qdd, joint, energy, torque);
}

// safety.energy_limit, safety.zone, safety.signed_indicator / unsigned_indicator (array forms)
struct LimitParams {
  double E_safe, k, d_safe, d_max;
  double limit(double d) const { return d <= d_max ? (d <= d_safe ? E_safe : E_safe + k * (d - d_safe)) : kInf; }
  double zone(double d) const { return d <= d_safe ? 0.0 : (d <= d_max ? 1.0 : 2.0); }
};

inline double npsign(double v) { return std::isnan(v) ? kNaN : (v > 0.0 ? 1.0 : (v < 0.0 ? -1.0 : 0.0)); }

inline double indicator(double m, double v, bool is_signed) {
  return is_signed ? 0.5 * npsign(v) * m * v * v : 0.5 * m * v * v;
}

// safety.max_approach_speed: the largest v with ½ sign(v) m v² ≤ E (E = +inf gives +inf)
inline double max_approach_speed(double E, double m) { return npsign(E) * std::sqrt(2.0 * std::abs(E) / m); }

constexpr double kMaxMassKg = 1e12;  // dynamics.MAX_MASS_KG

// dynamics.equivalent_mass_along: m_eq = 1 / (gᵀM⁻¹g), at most MAX_MASS_KG (from gᵀM⁻¹g, or from g and M's factor)
inline double equivalent_mass_of(double g_Minv_g) { return 1.0 / nmax(g_Minv_g, 1.0 / kMaxMassKg); }
inline double equivalent_mass(const Eigen::LLT<Eigen::MatrixXd>& M, const Vec& g) {
  return equivalent_mass_of(g.dot(M.solve(g)));
}

// One pair's geometry (safety.pair_geometry, array form): distance to the sphere, unit direction
// (+z for a coincident centre), approach speed.
struct Pair {
  double d, v;
  Eigen::Vector3d n;
};

Pair pair_geometry(const Eigen::Vector3d& p, const Eigen::Vector3d& w, const Eigen::Vector3d& c, double r,
                   const Eigen::Vector3d& vc) {
  const Eigen::Vector3d delta = c - p;
  const double norm = std::sqrt(delta.dot(delta));
  Pair g;
  g.n = norm <= 1e-9 ? Eigen::Vector3d(0.0, 0.0, 1.0) : Eigen::Vector3d(delta / norm);
  g.v = g.n.dot(w) - g.n.dot(vc);
  g.d = norm - r;
  return g;
}

// safety.brake_floor: a row the obstacle's own approach can break asks no more than the brake law gives.
struct Floor {
  bool floored, yielding;
  double row_limit;
};
Floor brake_floor(double mu, double v_rel, double v_robot, double dv, double due, double E, bool authority,
                  double brake_decay, double floor_slack, bool is_signed) {
  const double v_max = max_approach_speed(E, mu);
  const double own = v_rel - v_robot;
  Floor f;
  f.floored = indicator(mu, own - dv + due, is_signed) > E || own > v_max;
  const double v_floor = own + nmax(0.0, brake_decay * v_robot) + floor_slack;
  const bool loose = f.floored && v_floor > v_max;
  f.yielding = loose && (authority || indicator(mu, own - dv, is_signed) > E);
  f.row_limit = loose ? indicator(mu, v_floor, true) : E;
  return f;
}

// safety.point_pairs: J_now, J_hat stack the points' linear Jacobians (3P × n).
py::tuple point_pairs(const CMat& p_now, const CMat& J_now, const CMat& p_hat, const CMat& J_hat, const CVec& qd,
                      const CMat& M, const CMat& M_hat, const CMat& centre_now, const CMat& velocity_now,
                      const CMat& centre_next, const CMat& velocity_next, const CVec& radius,
                      const CVec& speed_margin, const CVec& position_margin, const Eigen::Ref<const BoolVec>& seen,
                      const Eigen::Ref<const BoolVec>& live, double E_safe, double k, double d_safe, double d_max,
                      bool is_signed, const CVec& speed_margin_due, const CVec& torque_limit, double brake_decay,
                      double dt, double floor_slack, double authority_min) {
  const Eigen::Index P = p_now.rows(), O = radius.size(), n = qd.size(), K = P * O;
  require(p_now.cols() == 3 && p_hat.rows() == P && p_hat.cols() == 3 && J_now.rows() == 3 * P &&
              J_now.cols() == n && J_hat.rows() == 3 * P && J_hat.cols() == n && M.rows() == n && M.cols() == n &&
              M_hat.rows() == n && M_hat.cols() == n && centre_now.rows() == O && centre_now.cols() == 3 &&
              velocity_now.rows() == O && velocity_now.cols() == 3 && centre_next.rows() == O &&
              centre_next.cols() == 3 && velocity_next.rows() == O && velocity_next.cols() == 3 &&
              speed_margin.size() == O && position_margin.size() == O && seen.size() == O && live.size() == O &&
              speed_margin_due.size() == O && torque_limit.size() == n,
          "point_pairs: inputs of mismatched sizes");
  const LimitParams lp{E_safe, k, d_safe, d_max};
  // M⁻¹ and M̂⁻¹ (dynamics.solve_spd, which refuses a matrix that is not positive definite)
  const Eigen::LLT<Eigen::MatrixXd> llt = spd_factor(M), llt_hat = spd_factor(M_hat);
  RowMat tel = RowMat::Constant(K, 7, kNaN), G = RowMat::Constant(K, n, kNaN), dir = RowMat::Constant(K, 3, kNaN);
  Vec a = Vec::Constant(K, kNaN), m = Vec::Constant(K, kNaN), E = Vec::Constant(K, kNaN), d = Vec::Constant(K, kNaN);
  Vec row_limit = Vec::Constant(K, kNaN);
  BoolVec yielding = BoolVec::Constant(K, false);
  for (Eigen::Index f = 0; f < P; ++f) {
    const Eigen::Vector3d w_now = J_now.middleRows(3 * f, 3) * qd, w_hat = J_hat.middleRows(3 * f, 3) * qd;
    for (Eigen::Index j = 0; j < O; ++j) {
      const Eigen::Index pk = f * O + j;
      if (seen[j]) {
        const Pair g = pair_geometry(p_now.row(f).transpose(), w_now, centre_now.row(j).transpose(), radius[j],
                                     velocity_now.row(j).transpose());
        const Vec gq = J_now.middleRows(3 * f, 3).transpose() * g.n;
        const double mk = equivalent_mass(llt, gq);
        tel.row(pk) << g.d, g.v, mk, indicator(mk, g.v, is_signed), lp.limit(g.d), lp.zone(g.d),
            indicator(mk, g.n.dot(w_now), is_signed);
      }
      if (live[j]) {
        const Pair g = pair_geometry(p_hat.row(f).transpose(), w_hat, centre_next.row(j).transpose(), radius[j],
                                     velocity_next.row(j).transpose());
        const Vec gq = J_hat.middleRows(3 * f, 3).transpose() * g.n;
        G.row(pk) = gq.transpose();
        m[pk] = equivalent_mass(llt_hat, gq);
        a[pk] = g.v + speed_margin[j];
        E[pk] = lp.limit(g.d - position_margin[j]);
        d[pk] = g.d;
        dir.row(pk) = g.n.transpose();
        // the torque box's reach |M⁻¹g|ᵀτ_max at q: the point's authority along n
        const double span = llt.solve(gq).cwiseAbs().dot(torque_limit);
        const Floor fl = brake_floor(m[pk], a[pk], g.n.dot(w_hat), speed_margin[j], speed_margin_due[j], E[pk],
                                     dt * span > authority_min, brake_decay, floor_slack, is_signed);
        row_limit[pk] = fl.row_limit;
        yielding[pk] = fl.yielding;
      }
    }
  }
  return py::make_tuple(tel, G, a, m, E, d, dir, row_limit, yielding);
}

// safety.arm_pairs: pair i on live slot slots[i] (end points, end velocities, margins δp, δv, δv
// due) and part parts[i] (m_H; E_safe, NaN: the global one), with its coal distance, witness on the
// part, unit normal and g at q̂. Fills the ARM_PAIR_COLUMNS (P × 11), floored, yielding, can_bind.
struct ArmPairs {
  RowMat cols;
  BoolVec floored, yielding, can_bind;
};
ArmPairs arm_pairs(const Eigen::Ref<const IndexVec>& slots, const Eigen::Ref<const IndexVec>& parts,
                   const CVec& distance, const CMat& on_part, const CMat& normal, const CMat& G, const CMat& end_a,
                   const CMat& end_b, const CMat& velocity_a, const CMat& velocity_b, const CVec& position_margin,
                   const CVec& speed_margin, const CVec& speed_margin_due, const CVec& body_mass,
                   const CVec& E_safe_part, const CVec& qd, const CMat& M_hat, const CMat& M, const CVec& b,
                   const CVec& torque_limit, const LimitParams& lp, bool is_signed, double brake_decay, double dt,
                   double floor_slack, double authority_min) {
  const Eigen::Index P = slots.size(), L = end_a.rows(), n = qd.size(), np = body_mass.size();
  require(parts.size() == P && distance.size() == P && on_part.rows() == P && on_part.cols() == 3 &&
              normal.rows() == P && normal.cols() == 3 && G.rows() == P && G.cols() == n && end_a.cols() == 3 &&
              end_b.rows() == L && end_b.cols() == 3 && velocity_a.rows() == L && velocity_a.cols() == 3 &&
              velocity_b.rows() == L && velocity_b.cols() == 3 && position_margin.size() == L &&
              speed_margin.size() == L && speed_margin_due.size() == L && E_safe_part.size() == np &&
              M_hat.rows() == n && M_hat.cols() == n && M.rows() == n && M.cols() == n && b.size() == n &&
              torque_limit.size() == n,
          "arm_stage: inputs of mismatched sizes");
  for (Eigen::Index i = 0; i < P; ++i)
    require(slots[i] >= 0 && slots[i] < L && parts[i] >= 0 && parts[i] < np, "arm_stage: slot or part out of range");
  const Eigen::LLT<Eigen::MatrixXd> llt = spd_factor(M), llt_hat = spd_factor(M_hat);
  // M̂⁻¹g and M⁻¹g of every pair, one solve each for all of them (columns)
  const Eigen::MatrixXd Gt = G.transpose(), X_hat = llt_hat.solve(Gt), X = llt.solve(Gt);
  ArmPairs out{RowMat(P, 11), BoolVec(P), BoolVec(P), BoolVec(P)};
  RowMat& cols = out.cols;
  BoolVec &floored = out.floored, &yielding = out.yielding, &can_bind = out.can_bind;
  for (Eigen::Index i = 0; i < P; ++i) {
    const Eigen::Index j = slots[i], part = parts[i];
    // the part's witness along its axis a → b: s ∈ [0, 1] (0 for a sphere)
    const Eigen::Vector3d a = end_a.row(j).transpose(), ab = end_b.row(j).transpose() - a;
    const double L2 = ab.dot(ab);
    double s = 0.0;
    if (L2 >= 1e-24) s = std::min(std::max((on_part.row(i).transpose() - a).dot(ab) / L2, 0.0), 1.0);
    const Eigen::Vector3d v_part = (1.0 - s) * velocity_a.row(j).transpose() + s * velocity_b.row(j).transpose();
    const Eigen::Vector3d nrm = normal.row(i).transpose();
    const double dp = position_margin[j], dv = speed_margin[j], due = speed_margin_due[j];
    const double d = distance[i] - dp;
    const double e_safe = std::isnan(E_safe_part[part]) ? lp.E_safe : E_safe_part[part];
    const double E = LimitParams{e_safe, lp.k, lp.d_safe, lp.d_max}.limit(d);
    const auto g = Gt.col(i);
    const double v_robot = g.dot(qd);
    const double v_rel = v_robot - nrm.dot(v_part) + dv;
    const double m_eq = equivalent_mass_of(g.dot(X_hat.col(i)));
    const double m_h = body_mass[part];
    const double mu = std::isinf(m_h) ? m_eq : 1.0 / (1.0 / m_eq + 1.0 / m_h);
    // the torque box's reach gᵀM⁻¹(τ − b) at q
    const auto gM = X.col(i);
    const double span = gM.cwiseAbs().dot(torque_limit), drift = gM.dot(b);
    const double v_lo = v_rel + dt * (-span - drift), v_hi = v_rel + dt * (span - drift);
    const Floor fl = brake_floor(mu, v_rel, v_robot, dv, due, E, dt * span > authority_min, brake_decay,
                                 floor_slack, is_signed);
    floored[i] = fl.floored;
    yielding[i] = fl.yielding;
    const double row_limit = fl.row_limit;
    can_bind[i] = indicator(mu, v_hi, is_signed) > row_limit || indicator(mu, v_lo, is_signed) > row_limit;
    cols.row(i) << d, v_rel, v_robot, m_eq, mu, indicator(mu, v_rel, is_signed), indicator(mu, v_robot, is_signed), E,
        row_limit, dv, dp;
  }
  return out;
}

// safety.arm_stage: arm_pairs, then the pairs that can bind by least margin E − S (stable; the
// first max_pairs get rows), then those that yield without a row; their telemetry (PAIR_VALUES)
// and zones; the pairs within contact_distance; those with a finite force limit, nearest first.
py::tuple arm_stage(const Eigen::Ref<const IndexVec>& slots, const Eigen::Ref<const IndexVec>& parts,
                    const CVec& distance, const CMat& on_part, const CMat& normal, const CMat& G, const CMat& end_a,
                    const CMat& end_b, const CMat& velocity_a, const CMat& velocity_b, const CVec& position_margin,
                    const CVec& speed_margin, const CVec& speed_margin_due, const CVec& body_mass,
                    const CVec& E_safe_part, const CVec& qd, const CMat& M_hat, const CMat& M, const CVec& b,
                    const CVec& torque_limit, double E_safe, double k, double d_safe, double d_max, bool is_signed,
                    double brake_decay, double dt, double floor_slack, double authority_min,
                    const CVec& part_force, double contact_distance, std::int64_t max_pairs,
                    std::int64_t max_force_rows) {
  require(part_force.size() == body_mass.size(), "arm_stage: inputs of mismatched sizes");
  const LimitParams lp{E_safe, k, d_safe, d_max};
  const ArmPairs pr = arm_pairs(slots, parts, distance, on_part, normal, G, end_a, end_b, velocity_a, velocity_b,
                                position_margin, speed_margin, speed_margin_due, body_mass, E_safe_part, qd, M_hat,
                                M, b, torque_limit, lp, is_signed, brake_decay, dt, floor_slack, authority_min);
  const RowMat& c = pr.cols;   // d, v_rel, v_robot, m_eq, mu, S, S_robot, E, row limit, δv, δp
  const Eigen::Index P = c.rows();
  // numpy's stable argsort: NaN keys last
  auto stable_by = [](std::vector<std::int64_t>& idx, auto key) {
    std::stable_sort(idx.begin(), idx.end(), [&](std::int64_t x, std::int64_t y) {
      const double kx = key(x), ky = key(y);
      return !std::isnan(kx) && (std::isnan(ky) || kx < ky);
    });
  };
  std::vector<std::int64_t> order, near, force;
  for (Eigen::Index i = 0; i < P; ++i)
    if (pr.can_bind[i]) order.push_back(i);
  stable_by(order, [&](std::int64_t i) { return c(i, 7) - c(i, 5); });
  const std::int64_t n_binding = static_cast<std::int64_t>(order.size());
  const std::int64_t n_kept = std::min(n_binding, std::max<std::int64_t>(max_pairs, 0));
  for (Eigen::Index i = 0; i < P; ++i)
    if (pr.yielding[i] && !pr.can_bind[i]) order.push_back(i);
  const Eigen::Index K = static_cast<Eigen::Index>(order.size());
  RowMat values(K, 10);
  Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1> zone(K);
  for (Eigen::Index r = 0; r < K; ++r) {
    const Eigen::Index i = order[r];
    const double mu = c(i, 4), share = nmin(c(i, 1) - c(i, 9), c(i, 2));   // safety.robot_share_speed
    values.row(r) << c(i, 0), c(i, 1), c(i, 3), c(i, 5), c(i, 7), c(i, 9), c(i, 10), mu, c(i, 6),
        indicator(mu, share, is_signed);
    zone[r] = static_cast<std::int64_t>(lp.zone(c(i, 0)));
  }
  for (Eigen::Index i = 0; i < P; ++i)
    if (c(i, 0) <= contact_distance) near.push_back(i);
  for (const std::int64_t i : near)
    if (std::isfinite(part_force[parts[i]])) force.push_back(i);
  stable_by(force, [&](std::int64_t i) { return c(i, 0); });
  if (static_cast<std::int64_t>(force.size()) > max_force_rows) force.resize(std::max<std::int64_t>(max_force_rows, 0));
  auto as_array = [](const std::vector<std::int64_t>& v) {
    return Eigen::Map<const Eigen::Matrix<std::int64_t, Eigen::Dynamic, 1>>(v.data(), static_cast<Eigen::Index>(v.size()))
        .eval();
  };
  return py::make_tuple(pr.cols, pr.floored, pr.yielding, pr.can_bind, as_array(order), n_kept, n_binding - n_kept,
                        values, zone, as_array(near), as_array(force));
}

}  // namespace

// qp.daqp_signed: the signed rows' bounds u_E = (v_max(E, m) − a)/δt (+inf where inactive),
// assemble, DAQP on the whitened QP (cost ½‖y‖² + cᵀy, rows [q̈ box; torque; energy], its
// default tolerances; `sense` as qp.py hands it over), q̈ = T y, τ clipped to the limits, verify.
// Returns (code, exit flag, iterations, backend time [s], τ, torque projection, q̈, joint, energy,
// torque excess); code 1 or 2 (as assemble) stops before DAQP, a flag other than 1 after it.
py::tuple daqp_signed(const CMat& M, const CVec& b, const CMat& J, const CVec& task_bias, const CVec& task_acc,
                      const CVec& qd, const CVec& w_task, double epsilon, const CVec& w_torque, double damping_weight,
                      double damping_gain, py::object posture, double continuity_weight, py::object torque_previous,
                      const CVec& joint_lower, const CVec& joint_upper, const CVec& torque_limit, double torque_margin,
                      const CMat& G, const CVec& a, const CVec& mass, const CVec& E,
                      const Eigen::Ref<const BoolVec>& linear, double dt, OutMat T, OutVec c, OutMat A, OutVec Ad,
                      OutVec l, OutVec u, Eigen::Ref<Eigen::VectorXi> sense) {
  const Eigen::Index n = b.size(), m = G.rows(), r = 2 * n + m;
  require(a.size() == m && mass.size() == m && E.size() == m && linear.size() == m && sense.size() == r,
          "daqp_signed: inputs of mismatched sizes");
  Vec u_E(m);
  for (Eigen::Index i = 0; i < m; ++i) {
    u_E[i] = std::isfinite(E[i]) ? (max_approach_speed(E[i], mass[i]) - a[i]) / dt : kInf;
  }
  const Vec none = Vec::Constant(n, kNaN);
  const int code = assemble(M, b, J, task_bias, task_acc, qd, w_task, epsilon, w_torque, damping_weight, damping_gain,
                            posture, continuity_weight, torque_previous, joint_lower, joint_upper, torque_limit,
                            torque_margin, G, u_E, T, c, A, Ad, l, u);
  if (code != 0) return py::make_tuple(code, 0, 0, 0.0, py::none(), 0.0, none, none, Vec(), 0.0);
  RowMat H = RowMat::Identity(n, n), A_r = A.block(0, 0, r, n);
  Vec f = c.head(n), upper(r), lower(r), x(n), lam(r);
  for (Eigen::Index i = 0; i < r; ++i) {
    upper[i] = std::min(u[i], 1e30);    // relaxation.DAQP_INFTY
    lower[i] = std::max(l[i], -1e30);
  }
  DAQPProblem qp = {static_cast<int>(n), static_cast<int>(r), 0, H.data(), f.data(), A_r.data(), upper.data(),
                    lower.data(), sense.data(), nullptr, 0, 0};
  DAQPSettings settings;
  daqp_default_settings(&settings);
  DAQPResult res = {x.data(), lam.data(), 0, 0, 0, 0, 0, 0, 0};
  const auto t0 = std::chrono::steady_clock::now();
  daqp_quadprog(&res, &qp, &settings);
  const double backend_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (res.exitflag != 1 || !x.allFinite())
    return py::make_tuple(code, res.exitflag, res.iter, backend_s, py::none(), 0.0, none, none, Vec(), 0.0);
  const Vec qdd_qp = T * x;
  const Vec tau_raw = M * qdd_qp + b;
  Vec tau(n);
  double projection = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    tau[i] = nmin(nmax(tau_raw[i], -torque_limit[i]), torque_limit[i]);
    projection = std::max(projection, std::abs(tau_raw[i] - tau[i]));
  }
  py::tuple checked = verify(M, b, joint_lower, joint_upper, torque_limit, tau, G, a, mass, E, linear, dt, true);
  return py::make_tuple(code, res.exitflag, res.iter, backend_s, tau, projection, checked[0], checked[1], checked[2],
                        checked[3]);
}

// tracks.estimate_tracks: S (K, 17) in STATE_COLUMNS' order -> (K, 12) in ESTIMATE_COLUMNS' order
RowMat estimate_tracks(const CMat& S, double t) {
  require(S.cols() == 17, "estimate_tracks: 17 state columns");
  RowMat out(S.rows(), 12);
  for (Eigen::Index k = 0; k < S.rows(); ++k) {
    const auto s = S.row(k);
    auto o = out.row(k);
    const bool has = s(0) > 0.0, known = s(8) > 0.0;
    const double h = s(9), resid = s(10), speed = s(11), due = s(12), v_h = s(13), a_h = s(14), timeout = s(15);
    if (!has) {   // never seen: no position, every margin unbounded
      o << 0.0, kNaN, kNaN, kNaN, 0.0, 0.0, 0.0, kInf, kInf, kInf, 0.0, kInf;
      continue;
    }
    double age = t - s(7);
    if (age < 0.0) age = 0.0;
    o(10) = s(16);
    o(11) = age;
    if (age > timeout && v_h > 0.0) {   // stale: held where last seen
      o(0) = 2.0;
      o.segment(1, 3) = s.segment(1, 3);
      o.segment(4, 3).setZero();
      o(7) = o(8) = o(9) = kInf;
      continue;
    }
    double dv, dp;   // tracks.estimate_margins
    if (known) {
      const double cap = v_h + speed, half_h = 0.5 * h;
      dv = nmin(a_h * (half_h + age), cap);
      dp = nmin(a_h * (half_h * age + 0.5 * age * age), cap * age);
    } else {
      dv = v_h;
      dp = v_h * age;
    }
    dv += resid;
    dp += resid * age;
    o(0) = 1.0;
    for (int i = 0; i < 3; ++i) o(1 + i) = s(1 + i) + s(4 + i) * age;
    o.segment(4, 3) = s.segment(4, 3);
    o(7) = dp;
    o(8) = dv;
    o(9) = age < h ? due : dv;
  }
  return out;
}

// momentum_observer.observer_step: I' = I + (δt (τ − b_prev + r) + (M − M_prev) q̇), r' = K_O (M q̇ − p0 − I').
py::tuple observer_step(const CMat& M, const CMat& M_prev, const CVec& b_prev, const CVec& qd, const CVec& tau,
                        const CVec& residual, const CVec& integral, const CVec& p0, double gain, double dt) {
  const Eigen::Index n = qd.size();
  require(M.rows() == n && M.cols() == n && M_prev.rows() == n && M_prev.cols() == n && b_prev.size() == n &&
              tau.size() == n && residual.size() == n && integral.size() == n && p0.size() == n,
          "observer_step: every vector needs one entry per joint, M and M_prev n x n");
  const Vec step = dt * ((tau - b_prev) + residual) + (M - M_prev) * qd;
  const Vec I = integral + step;
  const Vec r = gain * ((M * qd - p0) - I);
  return py::make_tuple(I, r);
}

// dynamics.cartesian_inertia_sqrt of one point: Λ^½ = U diag(1/√max(k, 1/m_max)) Uᵀ, K = J M⁻¹ Jᵀ = U diag(k) Uᵀ
Eigen::Matrix3d inertia_sqrt(const Eigen::LLT<Eigen::MatrixXd>& llt, const Eigen::Ref<const RowMat>& J) {
  const Eigen::MatrixXd X = llt.solve(J.transpose());    // M⁻¹ Jᵀ
  const Eigen::Matrix3d K = J * X;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(0.5 * (K + K.transpose()));
  Eigen::Matrix3d scaled = es.eigenvectors();
  for (int i = 0; i < 3; ++i) scaled.col(i) /= std::sqrt(nmax(es.eigenvalues()[i], 1.0 / kMaxMassKg));
  return scaled * es.eigenvectors().transpose();
}

// dynamics.cartesian_energy: ½‖Λ^½ J q̇‖² per point; J stacks the points' linear Jacobians (3K × n).
Vec cartesian_energy(const CMat& M, const CMat& J, const CVec& qd) {
  const Eigen::Index n = qd.size(), K = J.rows() / 3;
  require(M.rows() == n && M.cols() == n && J.cols() == n && J.rows() == 3 * K,
          "cartesian_energy: M n x n, J 3K x n, n velocities");
  const Eigen::LLT<Eigen::MatrixXd> llt = spd_factor(M);
  Vec E(K);
  for (Eigen::Index k = 0; k < K; ++k) {
    const Eigen::Vector3d w = inertia_sqrt(llt, J.middleRows(3 * k, 3)) * (J.middleRows(3 * k, 3) * qd);
    E[k] = 0.5 * w.dot(w);
  }
  return E;
}

// safety.cartesian_energy_row_arrays: point k's rows 6k … 6k + 5 along ±e₁ (its whitened velocity's
// direction, else x), ±e₂, ±e₃ (the Householder QR of [e₁ I], as LAPACK's), E = share_i E_safe.
py::tuple conservative_rows(const CMat& M, const CMat& J, const CVec& qd, double E_safe, const Eigen::Vector3d& share) {
  const Eigen::Index n = qd.size(), K = J.rows() / 3;
  require(M.rows() == n && M.cols() == n && J.cols() == n && J.rows() == 3 * K,
          "conservative_rows: M n x n, J 3K x n, n velocities");
  const Eigen::LLT<Eigen::MatrixXd> llt = spd_factor(M);
  RowMat G(6 * K, n);
  Vec a(6 * K), E(6 * K);
  for (Eigen::Index k = 0; k < K; ++k) {
    const RowMat Gk = inertia_sqrt(llt, J.middleRows(3 * k, 3)) * J.middleRows(3 * k, 3);   // w = G q̇
    const Eigen::Vector3d w0 = Gk * qd;
    const double speed = std::sqrt(w0.dot(w0));
    Eigen::Matrix<double, 3, 4> seeds;
    seeds.col(0) = speed > 1e-9 ? Eigen::Vector3d(w0 / speed) : Eigen::Vector3d::UnitX();
    seeds.rightCols<3>().setIdentity();
    const Eigen::HouseholderQR<Eigen::Matrix<double, 3, 4>> qr(seeds);
    const Eigen::Matrix3d basis = Eigen::Matrix3d(qr.householderQ()).transpose();   // rows e₁, e₂, e₃
    const RowMat Ge = basis * Gk;
    const Eigen::Vector3d ae = basis * w0;
    for (int i = 0; i < 3; ++i) {
      G.row(6 * k + 2 * i) = Ge.row(i);
      G.row(6 * k + 2 * i + 1) = -Ge.row(i);
      a[6 * k + 2 * i] = ae[i];
      a[6 * k + 2 * i + 1] = -ae[i];
      E[6 * k + 2 * i] = E[6 * k + 2 * i + 1] = share[i] * E_safe;
    }
  }
  return py::make_tuple(G, a, E);
}

PYBIND11_MODULE(_tick_kernels, mod) {
  mod.doc() = "The tick's compiled kernels (Eigen); qp.py holds their Python references.";
  // leaked on purpose: a static py::object would be destroyed after the interpreter
  static py::object* lin_alg_error = new py::object(py::module_::import("numpy.linalg").attr("LinAlgError"));
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const NotPositiveDefinite& e) {
      PyErr_SetString(lin_alg_error->ptr(), e.what());
    }
  });
  mod.def("joint_acceleration_bounds", &joint_acceleration_bounds);
  mod.def("qp_data_valid", &qp_data_valid);
  mod.def("assemble", &assemble);
  mod.def("verify", &verify);
  mod.def("point_pairs", &point_pairs);
  mod.def("arm_stage", &arm_stage);
  mod.def("daqp_signed", &daqp_signed);
  mod.def("estimate_tracks", &estimate_tracks);
  mod.def("observer_step", &observer_step);
  mod.def("cartesian_energy", &cartesian_energy);
  mod.def("conservative_rows", &conservative_rows);
  mod.attr("EIGEN_VERSION") = std::to_string(EIGEN_WORLD_VERSION) + "." + std::to_string(EIGEN_MAJOR_VERSION) +
                              "." + std::to_string(EIGEN_MINOR_VERSION);
}
