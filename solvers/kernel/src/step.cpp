#include "step.hpp"

#include <pinocchio/spatial/explog.hpp>

#include <algorithm>
#include <limits>

namespace qpik {

StepKernel::StepKernel(Arm& arm, const std::vector<int>& frame_ids, StepBoxes boxes)
    : lower(arm.dof()),
      upper(arm.dof()),
      configuration_lower(arm.dof()),
      configuration_upper(arm.dof()),
      arm_(arm),
      boxes_(std::move(boxes)),
      qp_(arm.dof()), J_(6, arm.dof()), A_(6, arm.dof()), H_(arm.dof(), arm.dof()),
      c_(arm.dof()) {
  const int n = arm.dof();
  for (int frame_id : frame_ids) {
    StepTask task;
    task.frame_id = frame_id;
    const int k = frame_id >= 0 ? 6 : n;
    task.cost = Eigen::VectorXd::Ones(k);
    task.target_q = Eigen::VectorXd::Zero(n);
    task.error.resize(k);
    if (frame_id >= 0) task.jacobian.resize(6, n);
    tasks_.push_back(std::move(task));
  }
}

bool StepKernel::bounds(const Eigen::Ref<const Eigen::VectorXd>& q, double dt) {
  const double inf = std::numeric_limits<double>::infinity();
  lower.setConstant(-inf);
  upper.setConstant(inf);
  // The same operations as the limits' compute_bounds and DiffIK._bounds, in the
  // same order, so the bounds are the Python step's to the bit.
  if (boxes_.configuration) {
    for (int i = 0; i < q.size(); ++i) {
      const double gain_q = boxes_.gain * q[i];
      configuration_lower[i] = boxes_.gain_lower[i] - gain_q;
      configuration_upper[i] = boxes_.gain_upper[i] - gain_q;
    }
    lower = configuration_lower;
    upper = configuration_upper;
  }
  if (boxes_.velocity) {
    for (int i = 0; i < q.size(); ++i) {
      const double reach = boxes_.velocity_limit[i] * dt;
      lower[i] = std::max(lower[i], -reach);
      upper[i] = std::min(upper[i], reach);
    }
  }
  for (int i = 0; i < q.size(); ++i) {
    if (lower[i] > upper[i]) return false;
  }
  return true;
}

int StepKernel::solve(const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& lower,
                      const Eigen::Ref<const Eigen::VectorXd>& upper, double damping,
                      Eigen::Ref<Eigen::VectorXd> dq) {
  H_.setZero();
  c_.setZero();
  Eigen::Matrix3d Jlog;
  for (StepTask& task : tasks_) {
    if (task.frame_id < 0) {
      // Posture: e = q_t - q, J = I, so A = W and W J^T W e is a product of diagonals.
      task.error = task.target_q - q;
      H_.diagonal().array() += task.cost.array().square();
      c_.array() -= task.gain * task.cost.array().square() * task.error.array();
      continue;
    }
    // Frame: e = [p_t - p; log3(R_t R^T)], J = [J_v; Jlog3(R_t R^T) J_w] (frame_task.py).
    arm_.pose_and_jacobian(q, task.frame_id, pose_, J_);
    task.error.head<3>() = task.target_pose.topRightCorner<3, 1>() - pose_.translation();
    const Eigen::Matrix3d E = task.target_pose.topLeftCorner<3, 3>() * pose_.rotation().transpose();
    task.error.tail<3>() = pinocchio::log3(E);
    pinocchio::Jlog3(E, Jlog);
    task.jacobian.topRows<3>() = J_.topRows<3>();
    task.jacobian.bottomRows<3>().noalias() = Jlog * J_.bottomRows<3>();
    A_.noalias() = task.cost.asDiagonal() * task.jacobian;
    H_.noalias() += A_.transpose() * A_;
    c_.noalias() -= A_.transpose() * (task.gain * task.cost.cwiseProduct(task.error));
  }
  H_.diagonal().array() += damping;
  return qp_.solve(H_, c_, lower, upper, dq);
}

}  // namespace qpik
