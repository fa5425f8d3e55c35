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
// (LOCAL_WORLD_ALIGNED throughout, as the reference.)
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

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

 private:
  void check(const CVec& x, const char* what) const {
    require(x.size() == model_.nv, std::string(what) + " needs one entry per joint");
  }

  void check_frame(int f) const { require(f >= 0 && f < model_.nframes, "frame index out of range"); }

  pin::Model model_;
  pin::Data data_;
  Vec zero_;
  Mat J_;
};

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
      .def("point_jacobian", &ArmModel::point_jacobian, py::arg("frame"));
}
