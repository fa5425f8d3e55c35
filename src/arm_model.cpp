// The tick's model stage compiled: Pinocchio's C++ algorithms on the arm's model, one call per
// state instead of a Python call per quantity. dynamics.RobotModel (Pinocchio's Python bindings)
// stays the reference; dynamics.CompiledRobotModel wraps this class, and test_dynamics holds the
// two equal. The model is handed over as numbers (joints, placements, inertias, frames) taken
// from the reference's pinocchio.Model, so both evaluate the same model.
//   state_terms(q, q̇)    M (symmetric), b; kinematics with q̈ = 0 (frame accelerations = J̇q̇),
//                         joint Jacobians, frame placements
//   predicted_terms(q)    M; placements and joint Jacobians, no velocities
//   frame_kinematics(f)   position, rotation, Jacobian, classical J̇q̇, angular velocity
//   point_jacobian(f)     position and linear Jacobian
//   set_collision, set_parts, arm_pairs   the whole arm's pairs at the last placements: every
//                         (collision object, live part) distance by coal (pairs whose bounding
//                         spheres are farther apart than d_max + δp culled first), and for those within
//                         d_max the witnesses, unit normal and g = J_Cᵀ n (the reference:
//                         collision.PairQueries and RobotGeometry.normal_jacobians, in whole_arm)
//   conservative_points   conservative mode: each object's point nearest to the held positions,
//                         its linear Jacobian and its place in the object's frame (the reference:
//                         whole_arm.ArmProtection.conservative_points on RobotGeometry)
//   task_errors, task_acceleration   the Cartesian task's pose errors (Pinocchio's log3) and the PD's
//                         acceleration (the reference: task.py)
//   leg_reference         the pick-and-place reference on a leg (Pinocchio's exp3; the reference:
//                         trajectory.leg_reference)
// (LOCAL_WORLD_ALIGNED throughout, as the reference.)
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <coal/distance.h>
#include <coal/shape/geometric_shapes.h>

#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;
namespace pin = pinocchio;

using Vec = Eigen::VectorXd;
using CVec = Eigen::Ref<const Vec>;
using Mat = Eigen::MatrixXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;   // numpy's C order, as the reference's
using Mat4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Points = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using IntVec = Eigen::Matrix<long, Eigen::Dynamic, 1>;

namespace {

constexpr auto kLWA = pin::LOCAL_WORLD_ALIGNED;

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("compiled arm model: " + what);
}

pin::SE3 placement(const Mat4& H) { return pin::SE3(Mat3(H.topLeftCorner<3, 3>()), H.topRightCorner<3, 1>()); }

pin::JointModel joint_model(const std::string& type, const Eigen::Vector3d& axis) {
  if (type == "JointModelRX") return pin::JointModelRX();
  if (type == "JointModelRY") return pin::JointModelRY();
  if (type == "JointModelRZ") return pin::JointModelRZ();
  if (type == "JointModelRevoluteUnaligned") return pin::JointModelRevoluteUnaligned(axis);
  throw std::invalid_argument("compiled arm model: joint type " + type +
                              " is not supported (revolute joints only); set solver.kernels: python");
}

constexpr double kCullMarginM = 1e-9;   // a pair is culled only this far past d_max (round-off)

// collision.rotation_z_to: a rotation whose third column is unit u (Frisvad's basis, Duff et al.)
Eigen::Matrix3d rotation_z_to(const Eigen::Vector3d& u) {
  const double x = u.x(), y = u.y(), z = u.z();
  const double sign = std::copysign(1.0, z);
  const double a = -1.0 / (sign + z);
  const double b = x * y * a;
  Eigen::Matrix3d R;
  R << 1.0 + sign * x * x * a, b, x, sign * b, sign + y * y * a, y, -sign * x, -y, z;
  return R;
}

// a link's coal shape and the radius of a sphere about the shape's origin that holds it
struct LinkShape {
  std::shared_ptr<coal::CollisionGeometry> shape;
  double reach;
};

LinkShape link_shape(const std::string& type, const Eigen::Vector3d& size) {
  const double r = size[0], h = size[1];
  if (type == "Cylinder") return {std::make_shared<coal::Cylinder>(r, 2.0 * h), std::sqrt(r * r + h * h)};
  if (type == "Capsule") return {std::make_shared<coal::Capsule>(r, 2.0 * h), r + h};
  if (type == "Sphere") return {std::make_shared<coal::Sphere>(r), r};
  if (type == "Box") return {std::make_shared<coal::Box>(2.0 * size[0], 2.0 * size[1], 2.0 * size[2]), size.norm()};
  throw std::invalid_argument("compiled arm model: collision shape " + type +
                              " is not supported (cylinder, capsule, sphere, box); set solver.kernels: python");
}

class ArmModel {
 public:
  // joints 1..N of the reference model: type, axis, parent, placement in the parent, inertia
  // (mass, centre of mass, rotational inertia at it); the armature; then the reference's frames
  // after its universe frame (names, parent joints, placements), so frame indices agree; gravity.
  ArmModel(const std::vector<std::string>& types, const std::vector<Eigen::Vector3d>& axes,
           const std::vector<int>& parents, const std::vector<Mat4>& placements, const std::vector<double>& masses,
           const std::vector<Eigen::Vector3d>& levers, const std::vector<Mat3>& inertias, const Vec& armature,
           const std::vector<std::string>& frame_names, const std::vector<int>& frame_parents,
           const std::vector<Mat4>& frame_placements, const Eigen::Vector3d& gravity) {
    const size_t n = types.size();
    require(axes.size() == n && parents.size() == n && placements.size() == n && masses.size() == n &&
                levers.size() == n && inertias.size() == n,
            "one axis, parent, placement and inertia per joint");
    require(frame_names.size() == frame_parents.size() && frame_parents.size() == frame_placements.size(),
            "one name, parent and placement per frame");
    for (size_t i = 0; i < n; ++i) {
      require(parents[i] >= 0 && parents[i] <= static_cast<int>(i), "a joint's parent precedes it");
      const auto id = model_.addJoint(parents[i], joint_model(types[i], axes[i]), placement(placements[i]),
                                      "joint_" + std::to_string(i + 1));
      model_.appendBodyToJoint(id, pin::Inertia(masses[i], levers[i], Mat3(inertias[i])), pin::SE3::Identity());
    }
    require(armature.size() == model_.nv, "one armature per joint");
    model_.armature = armature;
    model_.gravity.linear(gravity);
    for (size_t k = 0; k < frame_parents.size(); ++k) {
      require(frame_parents[k] >= 0 && frame_parents[k] < static_cast<int>(model_.njoints),
              "a frame's parent is a joint");
      model_.addFrame(pin::Frame(frame_names[k], frame_parents[k], placement(frame_placements[k]), pin::OP_FRAME),
                      false);
    }
    data_ = pin::Data(model_);
    zero_ = Vec::Zero(model_.nv);
    J_ = Mat::Zero(6, model_.nv);
  }

  int nv() const { return model_.nv; }
  int nframes() const { return model_.nframes; }

  RowMat mass_matrix(const CVec& q) {
    check(q, "q");
    pin::crba(model_, data_, q);
    data_.M.triangularView<Eigen::StrictlyLower>() = data_.M.transpose().triangularView<Eigen::StrictlyLower>();
    return data_.M;
  }

  Vec nonlinear_effects(const CVec& q, const CVec& qd) {
    check(q, "q");
    check(qd, "qd");
    return pin::nonLinearEffects(model_, data_, q, qd);
  }

  void update(const CVec& q, const CVec& qd) {
    check(q, "q");
    check(qd, "qd");
    pin::forwardKinematics(model_, data_, q, qd, zero_);
    pin::computeJointJacobians(model_, data_);
    pin::updateFramePlacements(model_, data_);
  }

  py::tuple state_terms(const CVec& q, const CVec& qd) {
    RowMat M = mass_matrix(q);
    Vec b = nonlinear_effects(q, qd);
    update(q, qd);
    return py::make_tuple(M, b);
  }

  RowMat predicted_terms(const CVec& q) {
    RowMat M = mass_matrix(q);
    pin::computeJointJacobians(model_, data_, q);
    pin::updateFramePlacements(model_, data_);
    return M;
  }

  // position, rotation, Jacobian, classical J̇q̇ (linear, angular) and angular velocity of a frame
  py::tuple frame_kinematics(int f) {
    check_frame(f);
    J_.setZero();
    pin::getFrameJacobian(model_, data_, f, kLWA, J_);
    const pin::Motion a = pin::getFrameClassicalAcceleration(model_, data_, f, kLWA);
    const pin::Motion v = pin::getFrameVelocity(model_, data_, f, kLWA);
    Eigen::Matrix<double, 6, 1> acc;
    acc << a.linear(), a.angular();
    const pin::SE3& oMf = data_.oMf[f];
    return py::make_tuple(Eigen::Vector3d(oMf.translation()), Mat3(oMf.rotation()), RowMat(J_), acc,
                          Eigen::Vector3d(v.angular()));
  }

  // position and linear Jacobian of a frame's origin (placements and joint Jacobians suffice)
  py::tuple point_jacobian(int f) {
    check_frame(f);
    J_.setZero();
    pin::getFrameJacobian(model_, data_, f, kLWA, J_);
    return py::make_tuple(Eigen::Vector3d(data_.oMf[f].translation()), RowMat(J_.topRows<3>()));
  }

  // joints' world placements (4×4 each) and the joint Jacobians in the world frame (6 × n), as
  // the reference's data.oMi and data.J
  std::vector<Mat4> joint_placements(const std::vector<int>& joints) const {
    std::vector<Mat4> H;
    for (int j : joints) {
      require(j >= 0 && j < static_cast<int>(model_.njoints), "joint index out of range");
      H.push_back(data_.oMi[j].toHomogeneousMatrix());
    }
    return H;
  }

  RowMat joint_jacobian() const { return data_.J; }

  // the collision objects: parent joint, placement in it, shape (type; radius and half length, or
  // half extents), the velocity columns of the joint's support (1/0); the request of the reference
  void set_collision(const std::vector<int>& joints, const std::vector<Mat4>& placements,
                     const std::vector<std::string>& types, const std::vector<Eigen::Vector3d>& sizes,
                     const RowMat& support_masks, double gjk_tolerance) {
    const size_t n = joints.size();
    require(placements.size() == n && types.size() == n && sizes.size() == n &&
                support_masks.rows() == static_cast<long>(n) && support_masks.cols() == model_.nv,
            "one placement, shape and support mask per collision object");
    objects_.clear();
    for (size_t k = 0; k < n; ++k) {
      require(joints[k] > 0 && joints[k] < static_cast<int>(model_.njoints), "a collision object's joint moves");
      objects_.push_back({joints[k], placement(placements[k]), link_shape(types[k], sizes[k])});
    }
    masks_ = support_masks;
    request_ = coal::DistanceRequest();
    request_.gjk_tolerance = gjk_tolerance;
    request_.enable_signed_distance = true;
    queries_.clear();
  }

  // the obstacle parts: radius, capsule (a segment's; its half length follows its end points) or sphere
  void set_parts(const std::vector<double>& radii, const std::vector<bool>& capsule) {
    require(radii.size() == capsule.size(), "one radius and kind per part");
    parts_.clear();
    part_radii_ = radii;
    for (size_t j = 0; j < radii.size(); ++j) {
      if (capsule[j])
        parts_.push_back(std::make_shared<coal::Capsule>(radii[j], 0.0));
      else
        parts_.push_back(std::make_shared<coal::Sphere>(radii[j]));
    }
    capsule_.assign(capsule.begin(), capsule.end());
    queries_.clear();
  }

  // every (object k, live part) pair at the last placements: the pairs with d − δp ≤ d_max, object
  // first, as (k, slot in live, d, C on the link, witness on the part, unit n from C, g = J_Cᵀ n)
  py::tuple arm_pairs(const std::vector<int>& live, const Points& a, const Points& b, const Vec& dps, double d_max) {
    const long L = static_cast<long>(live.size()), K = static_cast<long>(objects_.size());
    require(a.rows() == L && b.rows() == L && dps.size() == L, "one pair of end points and margin per live part");
    if (queries_.empty()) {
      queries_.reserve(objects_.size() * parts_.size());
      for (const auto& o : objects_)
        for (const auto& p : parts_) queries_.emplace_back(o.link.shape.get(), p.get());
    }
    std::vector<coal::Transform3s> part_pose(L);
    std::vector<Eigen::Vector3d> axes(L);   // b − a, and its squared length, for the culling
    std::vector<double> axis2(L);
    for (long i = 0; i < L; ++i) {
      const int j = live[i];
      require(j >= 0 && j < static_cast<int>(parts_.size()), "live part index out of range");
      const Eigen::Vector3d axis = b.row(i) - a.row(i);
      axes[i] = axis;
      axis2[i] = axis.squaredNorm();
      const double length = std::sqrt(axis.x() * axis.x() + axis.y() * axis.y() + axis.z() * axis.z());
      const Eigen::Matrix3d R = length > 1e-12 ? rotation_z_to(axis / length) : Eigen::Matrix3d::Identity();
      part_pose[i].setTransform(R, 0.5 * (a.row(i) + b.row(i)).transpose());
      if (capsule_[j]) static_cast<coal::Capsule*>(parts_[j].get())->halfLength = 0.5 * length;
    }
    std::vector<long> ks, slots;
    std::vector<double> dist;
    std::vector<Eigen::Vector3d> C, W, N;
    coal::DistanceResult res;
    for (long k = 0; k < K; ++k) {
      const auto& o = objects_[k];
      const pin::SE3 oMg = data_.oMi[o.joint] * o.placement;
      const coal::Transform3s T(oMg.rotation(), oMg.translation());
      const Eigen::Vector3d centre = oMg.translation();
      for (long i = 0; i < L; ++i) {
        // culled: the bounding spheres' gap exceeds d_max + δp, so the pair's distance does too
        const Eigen::Vector3d ai = a.row(i).transpose();
        const double s = axis2[i] > 0.0 ? std::min(std::max((centre - ai).dot(axes[i]) / axis2[i], 0.0), 1.0) : 0.0;
        const double gap = (centre - (ai + s * axes[i])).norm() - o.link.reach - part_radii_[live[i]];
        if (gap - dps[i] > d_max + kCullMarginM) continue;
        res.clear();
        const double d = queries_[k * parts_.size() + live[i]](T, part_pose[i], request_, res);
        if (!(d - dps[i] <= d_max)) continue;
        Eigen::Vector3d c1 = res.nearest_points[0], n = res.normal, c2;
        const double nn = n.norm();
        if (std::isfinite(nn) && nn >= 0.5) {   // coal gives a unit normal; guard anyway
          n /= nn;
          c2 = c1 + d * n;
        } else {                               // the normal from the witnesses instead
          c2 = res.nearest_points[1];
          const Eigen::Vector3d delta = c2 - c1;
          const double nd = delta.norm();
          n = nd > 1e-12 ? Eigen::Vector3d(delta / nd) : Eigen::Vector3d::UnitZ();
        }
        ks.push_back(k);
        slots.push_back(i);
        dist.push_back(d);
        C.push_back(c1);
        W.push_back(c2);
        N.push_back(n);
      }
    }
    const long P = static_cast<long>(ks.size());
    IntVec k_out(P), s_out(P);
    Vec d_out(P);
    Points C_out(P, 3), W_out(P, 3), N_out(P, 3);
    RowMat G(P, model_.nv);
    for (long p = 0; p < P; ++p) {
      k_out[p] = ks[p];
      s_out[p] = slots[p];
      d_out[p] = dist[p];
      C_out.row(p) = C[p];
      W_out.row(p) = W[p];
      N_out.row(p) = N[p];
      // nᵀ(J_v − [C]× J_ω) = nᵀJ_v + (C × n)ᵀJ_ω, on the columns of the object's joint's support
      const Eigen::Vector3d cn = C[p].cross(N[p]);
      G.row(p) = ((N[p].transpose() * data_.J.topRows<3>() + cn.transpose() * data_.J.bottomRows<3>()).array() *
                  masks_.row(ks[p]).array()).matrix();
    }
    return py::make_tuple(k_out, s_out, d_out, C_out, W_out, N_out, G);
  }

  // conservative mode (whole_arm.ArmProtection.conservative_points): per object k, its point
  // nearest to the nearest of the held positions (rows of `held`; a sphere of `probe_radius`
  // each, the first of equals), or its centre without any; at the last placements, as (C (K, 3),
  // linear Jacobians J_v − [C]× J_ω on the support (K·3, n), C in the object's frame (K, 3))
  py::tuple conservative_points(const Points& held, double probe_radius) {
    const long K = static_cast<long>(objects_.size()), H = held.rows();
    require(probe_radius > 0.0, "the probe's radius must be > 0");
    const auto probe = std::make_shared<coal::Sphere>(probe_radius);
    Points C(K, 3), local(K, 3);
    RowMat J(3 * K, model_.nv);
    coal::DistanceResult res;
    for (long k = 0; k < K; ++k) {
      const auto& o = objects_[k];
      const pin::SE3 oMg = data_.oMi[o.joint] * o.placement;
      const coal::Transform3s T(oMg.rotation(), oMg.translation());
      Eigen::Vector3d c = oMg.translation();
      double best = std::numeric_limits<double>::infinity();
      coal::ComputeDistance query(o.link.shape.get(), probe.get());
      for (long h = 0; h < H; ++h) {
        res.clear();
        const double d = query(T, coal::Transform3s(Mat3::Identity(), held.row(h).transpose()), request_, res);
        if (d < best) {
          best = d;
          c = res.nearest_points[0];
        }
      }
      C.row(k) = c;
      local.row(k) = oMg.rotation().transpose() * (c - oMg.translation());
      const auto Jv = data_.J.topRows<3>(), Jw = data_.J.bottomRows<3>();
      for (long r = 0; r < 3; ++r) {   // row r of J_v − [c]× J_ω
        const long a = (r + 1) % 3, b = (r + 2) % 3;
        J.row(3 * k + r) = ((Jv.row(r) - (c[a] * Jw.row(b) - c[b] * Jw.row(a))).array() * masks_.row(k).array()).matrix();
      }
    }
    return py::make_tuple(C, J, local);
  }

 private:
  void check(const CVec& x, const char* what) const {
    require(x.size() == model_.nv, std::string(what) + " needs one entry per joint");
  }

  void check_frame(int f) const { require(f >= 0 && f < model_.nframes, "frame index out of range"); }

  struct CollisionObject {
    int joint;
    pin::SE3 placement;   // in the joint's frame
    LinkShape link;
  };

  pin::Model model_;
  pin::Data data_;
  Vec zero_;
  Mat J_;
  std::vector<CollisionObject> objects_;
  std::vector<std::shared_ptr<coal::CollisionGeometry>> parts_;
  std::vector<bool> capsule_;
  std::vector<double> part_radii_;
  RowMat masks_;
  coal::DistanceRequest request_;
  std::vector<coal::ComputeDistance> queries_;   // object-major, every part; they keep the shapes by pointer
};

// task.saturate: e scaled down to norm `limit` (n = |e|), its direction kept
Eigen::Vector3d saturate(const Eigen::Vector3d& e, double limit, double n) { return n <= limit ? e : Eigen::Vector3d(e * (limit / n)); }

// task.task_errors: (e_p, e_o saturated, |e_p|, |e_o|), e_o = log3(R_ref Rᵀ)
py::tuple task_errors(const Eigen::Vector3d& p_ref, const Mat3& R_ref, const Eigen::Vector3d& position,
                      const Mat3& rotation, double max_position_error_m, double max_orientation_error_rad) {
  const Eigen::Vector3d e_p = p_ref - position;
  const Eigen::Vector3d e_o = pin::log3(Eigen::Matrix3d(R_ref * rotation.transpose()));
  const double n_p = std::sqrt(e_p.dot(e_p)), n_o = std::sqrt(e_o.dot(e_o));
  return py::make_tuple(saturate(e_p, max_position_error_m, n_p), saturate(e_o, max_orientation_error_rad, n_o),
                        n_p, n_o);
}

// trajectory.leg_reference: (p0 + s dp, ṡ dp, s̈ dp, R0 exp3(s u), ṡ w, s̈ w)
py::tuple leg_reference(const Eigen::Vector3d& p0, const Eigen::Vector3d& dp, const Mat3& R0, const Eigen::Vector3d& u,
                        const Eigen::Vector3d& w_dir, double s, double ds, double dds) {
  const Mat3 R = R0 * pin::exp3(Eigen::Vector3d(s * u));
  return py::make_tuple(Eigen::Vector3d(p0 + s * dp), Eigen::Vector3d(ds * dp), Eigen::Vector3d(dds * dp), R,
                        Eigen::Vector3d(ds * w_dir), Eigen::Vector3d(dds * w_dir));
}

// task.task_acceleration: [r² a_ref + kd (r v_ref − J_v q̇) + kp e_p; the same, angular]
Eigen::Matrix<double, 6, 1> task_acceleration(const Eigen::Vector3d& a_ref, const Eigen::Vector3d& v_ref,
                                              const Eigen::Vector3d& dw_ref, const Eigen::Vector3d& w_ref,
                                              const Eigen::Ref<const RowMat>& jacobian, const CVec& qd,
                                              const Eigen::Vector3d& e_p, const Eigen::Vector3d& e_o, double kp,
                                              double kd, double kp_o, double kd_o, double rate) {
  require(jacobian.rows() == 6 && jacobian.cols() == qd.size(), "task_acceleration: a 6 x nv Jacobian and nv velocities");
  const Eigen::Matrix<double, 6, 1> twist = jacobian * qd;
  const double r2 = rate * rate;
  Eigen::Matrix<double, 6, 1> acc;
  acc.head<3>() = r2 * a_ref + kd * (rate * v_ref - twist.head<3>()) + kp * e_p;
  acc.tail<3>() = r2 * dw_ref + kd_o * (rate * w_ref - twist.tail<3>()) + kp_o * e_o;
  return acc;
}

}  // namespace

PYBIND11_MODULE(_arm_model, m) {
  m.doc() = "The tick's model stage: Pinocchio's C++ algorithms (dynamics.RobotModel is the reference)";
  py::class_<ArmModel>(m, "ArmModel")
      .def(py::init<const std::vector<std::string>&, const std::vector<Eigen::Vector3d>&, const std::vector<int>&,
                    const std::vector<Mat4>&, const std::vector<double>&, const std::vector<Eigen::Vector3d>&,
                    const std::vector<Mat3>&, const Vec&, const std::vector<std::string>&, const std::vector<int>&,
                    const std::vector<Mat4>&, const Eigen::Vector3d&>(),
           py::arg("types"), py::arg("axes"), py::arg("parents"), py::arg("placements"), py::arg("masses"),
           py::arg("levers"), py::arg("inertias"), py::arg("armature"), py::arg("frame_names"),
           py::arg("frame_parents"), py::arg("frame_placements"), py::arg("gravity"))
      .def_property_readonly("nv", &ArmModel::nv)
      .def_property_readonly("nframes", &ArmModel::nframes)
      .def("mass_matrix", &ArmModel::mass_matrix, py::arg("q"))
      .def("nonlinear_effects", &ArmModel::nonlinear_effects, py::arg("q"), py::arg("qd"))
      .def("update", &ArmModel::update, py::arg("q"), py::arg("qd"))
      .def("state_terms", &ArmModel::state_terms, py::arg("q"), py::arg("qd"))
      .def("predicted_terms", &ArmModel::predicted_terms, py::arg("q"))
      .def("frame_kinematics", &ArmModel::frame_kinematics, py::arg("frame"))
      .def("point_jacobian", &ArmModel::point_jacobian, py::arg("frame"))
      .def("joint_placements", &ArmModel::joint_placements, py::arg("joints"))
      .def("joint_jacobian", &ArmModel::joint_jacobian)
      .def("set_collision", &ArmModel::set_collision, py::arg("joints"), py::arg("placements"), py::arg("types"),
           py::arg("sizes"), py::arg("support_masks"), py::arg("gjk_tolerance"))
      .def("set_parts", &ArmModel::set_parts, py::arg("radii"), py::arg("capsule"))
      .def("conservative_points", &ArmModel::conservative_points, py::arg("held"), py::arg("probe_radius"))
      .def("arm_pairs", &ArmModel::arm_pairs, py::arg("live"), py::arg("a"), py::arg("b"), py::arg("position_margins"),
           py::arg("d_max"));
  m.def("leg_reference", &leg_reference, py::arg("p0"), py::arg("dp"), py::arg("R0"), py::arg("u"), py::arg("w_dir"),
        py::arg("s"), py::arg("ds"), py::arg("dds"));
  m.def("task_errors", &task_errors, py::arg("p_ref"), py::arg("R_ref"), py::arg("position"), py::arg("rotation"),
        py::arg("max_position_error_m"), py::arg("max_orientation_error_rad"));
  m.def("task_acceleration", &task_acceleration, py::arg("a_ref"), py::arg("v_ref"), py::arg("dw_ref"),
        py::arg("w_ref"), py::arg("jacobian"), py::arg("qd"), py::arg("e_p"), py::arg("e_o"), py::arg("kp"),
        py::arg("kd"), py::arg("kp_o"), py::arg("kd_o"), py::arg("rate"));
}
