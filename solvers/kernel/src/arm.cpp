#include "arm.hpp"

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/serialization/model.hpp>

namespace qpik {

Arm::Arm(const std::string& model_text, const Eigen::Matrix4d& transform_base_world) {
  model_.loadFromString(model_text);
  data_ = pinocchio::Data(model_);
  base_is_world_ = transform_base_world.isIdentity(0.0);
  base_world_ = pinocchio::SE3(transform_base_world.topLeftCorner<3, 3>(),
                               transform_base_world.topRightCorner<3, 1>());
  rotated_.resize(6, model_.nv);
}

void Arm::pose_and_jacobian(const Eigen::Ref<const Eigen::VectorXd>& q, int frame_id,
                            pinocchio::SE3& pose, Matrix6x& jacobian) {
  jacobian.setZero();
  pinocchio::computeFrameJacobian(model_, data_, q, static_cast<pinocchio::FrameIndex>(frame_id),
                                  pinocchio::LOCAL_WORLD_ALIGNED, jacobian);
  to_base(frame_id, pose, jacobian);
}

void Arm::prepare(const Eigen::Ref<const Eigen::VectorXd>& q) {
  pinocchio::computeJointJacobians(model_, data_, q);
  pinocchio::updateFramePlacements(model_, data_);
}

void Arm::frame_jacobian(int frame_id, pinocchio::SE3& pose, Matrix6x& jacobian) {
  jacobian.setZero();
  pinocchio::getFrameJacobian(model_, data_, static_cast<pinocchio::FrameIndex>(frame_id),
                              pinocchio::LOCAL_WORLD_ALIGNED, jacobian);
  to_base(frame_id, pose, jacobian);
}

void Arm::to_base(int frame_id, pinocchio::SE3& pose, Matrix6x& jacobian) {
  const pinocchio::SE3& world = data_.oMf[static_cast<std::size_t>(frame_id)];
  if (base_is_world_) {
    pose = world;
    return;
  }
  pose = base_world_ * world;
  const Eigen::Matrix3d& R = base_world_.rotation();
  rotated_.topRows<3>().noalias() = R * jacobian.topRows<3>();
  rotated_.bottomRows<3>().noalias() = R * jacobian.bottomRows<3>();
  jacobian = rotated_;
}

}  // namespace qpik
