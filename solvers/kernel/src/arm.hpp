// A serial arm's kinematics for the kernel: its own copy of the Pinocchio model
// and its own Data, the pose of the base in Pinocchio's world.
#pragma once

#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include <Eigen/Core>
#include <string>

namespace qpik {

using Matrix6x = Eigen::Matrix<double, 6, Eigen::Dynamic>;

class Arm {
 public:
  // model_text: pinocchio.Model.saveToString() of the robot's (reduced) model;
  // transform_base_world: the inverse of the base frame's pose in the world.
  Arm(const std::string& model_text, const Eigen::Matrix4d& transform_base_world);

  int dof() const { return model_.nv; }
  int frames() const { return static_cast<int>(model_.frames.size()); }
  const pinocchio::Model& model() const { return model_; }

  // The frame's pose in the base frame and its Jacobian with the frame's origin
  // as reference point and the base's axes (Pinocchio's LOCAL_WORLD_ALIGNED,
  // rotated into the base): what PinocchioRobot.unchecked_jacobian_and_pose
  // returns for that reference.
  void pose_and_jacobian(const Eigen::Ref<const Eigen::VectorXd>& q, int frame_id,
                         pinocchio::SE3& pose, Matrix6x& jacobian);

  // Many frames at one q: prepare(q) computes the placements and every joint's
  // Jacobian once, then frame_jacobian gives each frame's pose and Jacobian as
  // pose_and_jacobian does (one forward pass instead of one per frame).
  void prepare(const Eigen::Ref<const Eigen::VectorXd>& q);
  void frame_jacobian(int frame_id, pinocchio::SE3& pose, Matrix6x& jacobian);

 private:
  // The frame's placement in data_ (world) and its world-aligned Jacobian, in the base.
  void to_base(int frame_id, pinocchio::SE3& pose, Matrix6x& jacobian);

  pinocchio::Model model_;
  pinocchio::Data data_;
  bool base_is_world_;
  pinocchio::SE3 base_world_;
  Matrix6x rotated_;  // the rotated Jacobian's buffer, sized once
};

}  // namespace qpik
