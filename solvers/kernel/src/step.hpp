// The plain weighted step of DiffIK (qpik/solvers/diff_ik.py) for frame and
// posture tasks within box bounds, in C++: the tasks' errors and Jacobians,
//   H = sum_k (W_k J_k)^T (W_k J_k) + lambda I,   c = -sum_k (W_k J_k)^T (alpha_k W_k e_k),
// and the box QP. docs/formulation.md states the problem; the Python step is
// the reference that the tests hold this one equal to.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "arm.hpp"
#include "box_qp.hpp"

namespace qpik {

// One task of a step: a frame's pose (frame_id >= 0) or the posture (frame_id < 0).
struct StepTask {
  int frame_id = -1;
  // Per step: a frame's target pose in the base frame (4x4) or the posture's
  // target configuration (n), the costs (diag W: 6 or n) and the gain alpha.
  Eigen::Matrix4d target_pose = Eigen::Matrix4d::Identity();
  Eigen::VectorXd target_q, cost;
  double gain = 1.0;
  // What the step computed: e (k) and J (k x n); a posture's J is I and not written.
  Eigen::VectorXd error;
  Eigen::MatrixXd jacobian;
};

// The box limits the kernel computes itself: ConfigurationLimit's
// gain (q_min - q) <= dq <= gain (q_max - q) and VelocityLimit's |dq| <= v_max dt
// (qpik/solvers/limits), each optional, intersected.
struct StepBoxes {
  bool configuration = false;
  double gain = 1.0;
  Eigen::VectorXd gain_lower, gain_upper;  // gain q_min, gain q_max
  bool velocity = false;
  Eigen::VectorXd velocity_limit;
};

class StepKernel {
 public:
  StepKernel(Arm& arm, const std::vector<int>& frame_ids, StepBoxes boxes);

  std::vector<StepTask>& tasks() { return tasks_; }

  // Fills each task's error and Jacobian at q, builds the QP and solves it
  // within [lower, upper]; returns the QP's iterations (negative: it failed,
  // see BoxQP::solve) and writes dq.
  int solve(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& lower,
            const Eigen::Ref<const Eigen::VectorXd>& upper, double damping,
            Eigen::Ref<Eigen::VectorXd> dq);

  // The boxes at (q, dt): configuration_lower/upper the configuration limit's own
  // box (when it is one of them), lower/upper the intersection. Returns false
  // when they contradict each other on a joint (the Python step relaxes them).
  bool bounds(const Eigen::Ref<const Eigen::VectorXd>& q, double dt);

  const StepBoxes& boxes() const { return boxes_; }
  Eigen::VectorXd lower, upper, configuration_lower, configuration_upper;

  void reset() { qp_.reset(); }

 private:
  Arm& arm_;
  std::vector<StepTask> tasks_;
  StepBoxes boxes_;
  BoxQP qp_;
  pinocchio::SE3 pose_;
  Matrix6x J_;
  Eigen::Matrix<double, 6, Eigen::Dynamic> A_;  // a frame task's W J
  Eigen::MatrixXd H_;
  Eigen::VectorXd c_;
};

}  // namespace qpik
