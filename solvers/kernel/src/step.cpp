#include "step.hpp"

#include <pinocchio/spatial/explog.hpp>

#include <algorithm>
#include <cmath>
#include <chrono>
#include <limits>

namespace qpik {

namespace {

// Rows of every task's error: 6 for a frame's pose, n for a joint-space task.
int stacked_rows(const std::vector<int>& frame_ids, int n) {
  int rows = 0;
  for (int frame_id : frame_ids) rows += frame_id >= 0 ? 6 : n;
  return rows;
}

// RowQP's failures as the step reports them, apart from the binding's own -3 and -4:
// -6 dependent working rows, -7 no point meets every row and bound (RowQP's -3 and -4).
int row_failure(int code) { return code == -3 ? -6 : code == -4 ? -7 : code; }

}  // namespace

StepKernel::StepKernel(Arm& arm, const std::vector<int>& frame_ids, StepBoxes boxes,
                       RobotLimits limits, std::vector<int> speed_frames)
    : lower(arm.dof()),
      upper(arm.dof()),
      arm_(arm),
      boxes_(std::move(boxes)),
      limits_(std::move(limits)),
      qp_(arm.dof()), J_(6, arm.dof()), A_(6, arm.dof()), H_(arm.dof(), arm.dof()),
      c_(arm.dof()),
      cholesky_(arm.dof()),
      answers_(arm.dof(), 3),
      images_(std::max(6, arm.dof()), 3),  // a frame task's 6 rows, or n
      stacked_(stacked_rows(frame_ids, arm.dof()), arm.dof()),
      speed_frames_(std::move(speed_frames)) {
  const int n = arm.dof();
  // dodecahedron_normals(): (0, s1, s2) and its two cyclic shifts, s1 = +-1, s2 = +-phi,
  // over sqrt(1 + phi^2), in that order.
  const double phi = (1.0 + std::sqrt(5.0)) / 2.0, norm = std::sqrt(1.0 + phi * phi);
  int face = 0;
  for (double s1 : {1.0, -1.0}) {
    for (double s2 : {phi, -phi}) {
      const Eigen::RowVector3d v(0.0, s1, s2);
      normals_.row(face++) = Eigen::RowVector3d(v[0], v[1], v[2]) / norm;
      normals_.row(face++) = Eigen::RowVector3d(v[2], v[0], v[1]) / norm;
      normals_.row(face++) = Eigen::RowVector3d(v[1], v[2], v[0]) / norm;
    }
  }
  for (int frame_id : frame_ids) {
    StepTask task;
    task.frame_id = frame_id;
    const int k = frame_id >= 0 ? 6 : n;
    task.cost = Eigen::VectorXd::Ones(k);
    task.target_q = Eigen::VectorXd::Zero(n);
    task.error.resize(k);
    if (frame_id >= 0) task.jacobian.resize(6, n);
    if (frame_id == kJointLimit) task.jacobian.setZero(n, n);
    tasks_.push_back(std::move(task));
  }
}

int StepKernel::own_rows() const {
  return 2 * ((boxes_.configuration ? 1 : 0) + (boxes_.velocity ? 1 : 0) +
              (boxes_.acceleration ? 1 : 0) + (boxes_.braking ? 1 : 0));
}

bool StepKernel::bounds(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
                        const Eigen::VectorXd* velocity_previous) {
  const double inf = std::numeric_limits<double>::infinity();
  const int n = static_cast<int>(q.size());
  own.resize(own_rows(), n);
  int row = 0;
  // The same operations as the limits' compute_bounds, in the same order, so each box
  // is the Python limit's to the bit.
  if (boxes_.configuration) {
    for (int i = 0; i < n; ++i) {
      const double gain_q = boxes_.gain * q[i];
      own(row, i) = boxes_.gain_lower[i] - gain_q;
      own(row + 1, i) = boxes_.gain_upper[i] - gain_q;
    }
    row += 2;
  }
  if (boxes_.velocity) {
    for (int i = 0; i < n; ++i) {
      const double reach = boxes_.velocity_limit[i] * dt;
      own(row, i) = -reach;
      own(row + 1, i) = reach;
    }
    row += 2;
  }
  if (boxes_.acceleration) {
    for (int i = 0; i < n; ++i) {
      const double reach = boxes_.acceleration_limit[i] * (dt * dt);
      const double centre = velocity_previous == nullptr ? 0.0 : (*velocity_previous)[i] * dt;
      own(row, i) = velocity_previous == nullptr ? -reach : centre - reach;
      own(row + 1, i) = velocity_previous == nullptr ? reach : centre + reach;
    }
    row += 2;
  }
  if (boxes_.braking) {
    // 2 D / (sqrt(1 + k D) + 1): infinite room (an unlimited joint) reaches infinitely.
    const auto reach = [](double room, double k) {
      return std::isinf(room) ? room : 2.0 * room / (std::sqrt(1.0 + k * room) + 1.0);
    };
    for (int i = 0; i < n; ++i) {
      const double k = 2.0 / (boxes_.braking_acceleration[i] * (dt * dt));
      const double room_up = std::max(boxes_.braking_upper[i] - q[i], 0.0);
      const double room_down = std::max(q[i] - boxes_.braking_lower[i], 0.0);
      own(row, i) = -reach(room_down, k);
      own(row + 1, i) = reach(room_up, k);
    }
    row += 2;
  }
  lower.setConstant(n, -inf);
  upper.setConstant(n, inf);
  for (int r = 0; r < row; r += 2) {
    lower = lower.cwiseMax(own.row(r).transpose());
    upper = upper.cwiseMin(own.row(r + 1).transpose());
  }
  for (int i = 0; i < n; ++i) {
    if (lower[i] > upper[i]) return false;
  }
  return true;
}

int StepKernel::link(int frame_id) {
  for (std::size_t k = 0; k < link_frames_.size(); ++k) {
    if (link_frames_[k] == frame_id) return static_cast<int>(k);
  }
  link_frames_.push_back(frame_id);
  link_poses_.emplace_back();
  link_jacobians_.emplace_back(6, arm_.dof());
  arm_.frame_jacobian(frame_id, link_poses_.back(), link_jacobians_.back());
  return static_cast<int>(link_frames_.size()) - 1;
}

void StepKernel::rows(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
                      const std::vector<double>& face_speeds, const CollisionPairs* pairs,
                      std::vector<char>& kept) {
  const int n = static_cast<int>(q.size());
  int active = 0;
  for (double speed : face_speeds) active += std::isfinite(speed) ? 1 : 0;
  // The pairs' rows first, into pair_rows_: which of them are kept decides G's size.
  const int m = pairs == nullptr ? 0 : static_cast<int>(pairs->distance.size());
  kept.assign(m, 0);
  int keep = 0;
  if (m > 0) {
    arm_.prepare(q);
    link_frames_.clear();
    link_poses_.clear();
    link_jacobians_.clear();
    pair_rows_.resize(m, n);
    Eigen::Matrix<double, 1, 6> wrench;
    for (int i = 0; i < m; ++i) {
      const Eigen::RowVector3d normal = pairs->normal.row(i);
      // [n; r x n]^T J of the witness point r from the link's origin (_normal_rates).
      const auto rate = [&](int frame_id, const Eigen::RowVector3d& point) {
        const int k = link(frame_id);
        const Eigen::RowVector3d lever = point - link_poses_[k].translation().transpose();
        wrench.head<3>() = normal;
        wrench.tail<3>() = lever.cross(normal);
        return Eigen::RowVectorXd(wrench * link_jacobians_[k]);
      };
      pair_rows_.row(i) = rate(pairs->frame_a[i], pairs->point_a.row(i));
      if (pairs->frame_b[i] >= 0) pair_rows_.row(i) -= rate(pairs->frame_b[i], pairs->point_b.row(i));
      if (pair_rows_.row(i).norm() > pairs->still) {
        kept[i] = 1;
        ++keep;
      }
    }
  }
  G.resize(12 * active + keep, n);
  h.resize(12 * active + keep);
  row_keys_.resize(static_cast<std::size_t>(12 * active + keep));
  int row = 0;
  for (std::size_t k = 0; k < speed_frames_.size() && k < face_speeds.size(); ++k) {
    if (!std::isfinite(face_speeds[k])) continue;  // inactive: no rows this step
    arm_.pose_and_jacobian(q, speed_frames_[k], pose_, J_);
    G.middleRows(row, 12).noalias() = normals_ * J_.topRows<3>();
    h.segment(row, 12).setConstant(face_speeds[k] * dt);
    for (int face = 0; face < 12; ++face) row_keys_[row + face] = 12LL * static_cast<long long>(k) + face;
    row += 12;
  }
  for (int i = 0; i < m; ++i) {
    if (!kept[i]) continue;
    // a pair's row by its two geometries (an obstacle's index is negative)
    row_keys_[row] = (1LL << 40) + (static_cast<long long>(pairs->geometry_a[i]) << 20) +
                     (static_cast<long long>(pairs->other[i]) + (1LL << 19));
    G.row(row) = pair_rows_.row(i);
    h[row++] = std::max(pairs->gain * (pairs->distance[i] - pairs->minimum_distance),
                        -pairs->recovery_speed * dt);
  }
}

void StepKernel::evaluate(const Eigen::Ref<const Eigen::VectorXd>& q) {
  Eigen::Matrix3d Jlog;
  for (StepTask& task : tasks_) {
    if (task.frame_id == kJointLimit) {
      // Joint-limit bands (joint_limit_task.py): e_i = u_i - q_i above the band's upper
      // edge u_i = q_max - margin r_i, l_i - q_i below its lower edge, else 0; J = diag(active).
      for (int i = 0; i < q.size(); ++i) {
        const double span = limits_.upper[i] - limits_.lower[i];
        const bool limited = std::isfinite(span);
        const double band_lower =
            limited ? limits_.lower[i] + task.margin * span : -std::numeric_limits<double>::infinity();
        const double band_upper =
            limited ? limits_.upper[i] - task.margin * span : std::numeric_limits<double>::infinity();
        const bool above = q[i] > band_upper, below = q[i] < band_lower;
        task.error[i] = above ? band_upper - q[i] : below ? band_lower - q[i] : 0.0;
        task.jacobian(i, i) = above || below ? 1.0 : 0.0;
      }
    } else if (task.frame_id == kPosture) {
      task.error = task.target_q - q;  // J = I, not written
    } else {
      // Frame: e = [p_t - p; log3(R_t R^T)], J = [J_v; Jlog3(R_t R^T) J_w] (frame_task.py).
      arm_.pose_and_jacobian(q, task.frame_id, pose_, J_);
      task.error.head<3>() = task.target_pose.topRightCorner<3, 1>() - pose_.translation();
      const Eigen::Matrix3d E =
          task.target_pose.topLeftCorner<3, 3>() * pose_.rotation().transpose();
      task.error.tail<3>() = pinocchio::log3(E);
      pinocchio::Jlog3(E, Jlog);
      task.jacobian.topRows<3>() = J_.topRows<3>();
      task.jacobian.bottomRows<3>().noalias() = Jlog * J_.bottomRows<3>();
    }
  }
}

void StepKernel::objective(const std::vector<int>& members, double damping) {
  H_.setZero();
  c_.setZero();
  for (int k : members) {
    const StepTask& task = tasks_[k];
    if (task.frame_id == kJointLimit) {
      for (int i = 0; i < H_.rows(); ++i) {
        const double weight = task.cost[i] * task.jacobian(i, i);
        H_(i, i) += weight * weight;
        c_[i] -= weight * (task.gain * task.cost[i] * task.error[i]);
      }
    } else if (task.frame_id == kPosture) {
      // A = W, so W J^T W e is a product of diagonals.
      H_.diagonal().array() += task.cost.array().square();
      c_.array() -= task.gain * task.cost.array().square() * task.error.array();
    } else {
      A_.noalias() = task.cost.asDiagonal() * task.jacobian;
      H_.noalias() += A_.transpose() * A_;
      c_.noalias() -= A_.transpose() * (task.gain * task.cost.cwiseProduct(task.error));
    }
  }
  H_.diagonal().array() += damping;
}

bool StepKernel::damping(const DampingRule& rule, const std::vector<int>& top, double given,
                         double& out) {
  double lambda = given;
  if (rule.kind == DampingRule::kErrorAdaptive) {
    stack(top, level_A_, level_b_);
    lambda = rule.base + rule.scale * level_b_.squaredNorm();
  } else if (rule.kind == DampingRule::kSingularValue) {
    stack(top, level_A_, level_b_);
    const int rows = static_cast<int>(level_A_.rows()), n = static_cast<int>(level_A_.cols());
    lambda = 0.0;
    if (rows > 0) {
      if (!svd_.compute(level_A_, rows, n, values_)) return false;
      const double sigma_min = values_[values_.size() - 1];
      if (sigma_min < rule.epsilon) {
        const double ratio = sigma_min / rule.epsilon;
        const double root = rule.lambda_max * std::sqrt(1.0 - ratio * ratio);
        lambda = root * root;
      }
    }
  }
  out = lambda > rule.floor ? lambda : rule.floor;
  return true;
}

int StepKernel::solve(const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& lower,
                      const Eigen::Ref<const Eigen::VectorXd>& upper, const DampingRule& rule,
                      const std::vector<int>& top, double& damping,
                      Eigen::Ref<Eigen::VectorXd> dq) {
  evaluate(q);
  if (!this->damping(rule, top, damping, damping)) return -5;
  everyone_.resize(tasks_.size());
  for (std::size_t k = 0; k < tasks_.size(); ++k) everyone_[k] = static_cast<int>(k);
  objective(everyone_, damping);
  if (G.rows() > 0) return row_failure(row_qp_.solve(H_, c_, lower, upper, G, h, dq, &row_keys_));
  return qp_.solve(H_, c_, lower, upper, dq);
}

void StepKernel::stack(const std::vector<int>& members, Eigen::MatrixXd& A, Eigen::VectorXd& b) const {
  const int n = static_cast<int>(H_.rows());
  int rows = 0;
  for (int k : members) rows += static_cast<int>(tasks_[k].error.size());
  A.setZero(rows, n);
  b.resize(rows);
  int row = 0;
  for (int k : members) {
    const StepTask& task = tasks_[k];
    const int size = static_cast<int>(task.error.size());
    // The task's residual (A, b) = (W J, alpha W e), as Task.write_qp_residual writes it.
    if (task.frame_id >= 0) {
      A.middleRows(row, size).noalias() = task.cost.asDiagonal() * task.jacobian;
    } else {
      for (int i = 0; i < size; ++i) {
        A(row + i, i) = task.frame_id == kPosture ? task.cost[i] : task.cost[i] * task.jacobian(i, i);
      }
    }
    b.segment(row, size) = task.gain * task.cost.cwiseProduct(task.error);
    row += size;
  }
}

int StepKernel::solve_strict(const Eigen::Ref<const Eigen::VectorXd>& q,
                             const Eigen::Ref<const Eigen::VectorXd>& lower,
                             const Eigen::Ref<const Eigen::VectorXd>& upper,
                             const DampingRule& rule, double& damping,
                             const std::vector<std::vector<int>>& levels,
                             Eigen::Ref<Eigen::VectorXd> dq, std::vector<LevelOutcome>& outcomes,
                             Eigen::VectorXd& top_singular_values) {
  using Clock = std::chrono::steady_clock;
  const double eps = std::numeric_limits<double>::epsilon();
  const int n = static_cast<int>(q.size());
  outcomes.clear();
  evaluate(q);
  if (!this->damping(rule, levels[0], damping, damping)) return -5;
  // The top level: the weighted QP of its tasks within the bounds (solve_weighted).
  objective(levels[0], damping);
  Clock::time_point start = Clock::now();
  const int top = G.rows() > 0
                      ? row_failure(row_qp_.solve(H_, c_, lower, upper, G, h, dq, &row_keys_))
                      : qp_.solve(H_, c_, lower, upper, dq);
  if (top < 0) return top;
  outcomes.push_back({n, top, std::chrono::duration<double, std::micro>(Clock::now() - start).count()});
  int iterations = top;
  // Each lower level in what the higher ones leave free, dq + Z_p z (solve_strict and
  // NullSpaceChain): Z_{p+1} = Z_p V_p[:, rank:], with A_p Z_p = U_p S_p V_p^T.
  basis_.setIdentity(n, n);
  for (std::size_t p = 1; p < levels.size(); ++p) {
    stack(levels[p - 1], level_A_, level_b_);
    if (basis_.cols() > 0) {
      projected_.noalias() = level_A_ * basis_;
      const int m = static_cast<int>(projected_.rows()), r = static_cast<int>(projected_.cols());
      if (!svd_.compute(projected_, m, r, values_, &vt_)) return -5;
      if (p == 1) top_singular_values = values_;
      // level_rank_tolerance: max(m, n) eps ||A_p||_F, relative to the level itself.
      const double tolerance =
          std::max(static_cast<double>(level_A_.rows()), static_cast<double>(n)) * eps *
          level_A_.norm();
      int rank = 0;
      for (Eigen::Index i = 0; i < values_.size(); ++i) rank += values_[i] > tolerance ? 1 : 0;
      next_basis_.noalias() = basis_ * vt_.bottomRows(r - rank).transpose();
      basis_ = next_basis_;
    }
    const int r = static_cast<int>(basis_.cols());
    if (r == 0) {
      outcomes.push_back({0, 0, 0.0});
      continue;
    }
    start = Clock::now();
    stack(levels[p], level_A_, level_b_);
    projected_.noalias() = level_A_ * basis_;
    level_H_.noalias() = projected_.transpose() * projected_;
    level_H_.diagonal().array() += damping;
    residual_.noalias() = level_A_ * dq;
    residual_ -= level_b_;
    level_c_.noalias() = projected_.transpose() * residual_;
    level_c_.noalias() += damping * (basis_.transpose() * dq);
    // Every bound as rows on z: Z_i z <= upper_i - dq_i, -Z_i z <= dq_i - lower_i (finite
    // sides, upper ones first), each side clipped at 0 so that z = 0 stays feasible.
    // The row limits' rows too: G Z z <= h - G dq (_shifted_rows), after the bounds'.
    int rows = static_cast<int>(G.rows());
    for (int i = 0; i < n; ++i) rows += (std::isfinite(upper[i]) ? 1 : 0) + (std::isfinite(lower[i]) ? 1 : 0);
    level_G_.resize(rows, r);
    level_h_.resize(rows);
    int row = 0;
    for (int i = 0; i < n; ++i) {
      if (!std::isfinite(upper[i])) continue;
      level_G_.row(row) = basis_.row(i);
      level_h_[row++] = std::max(upper[i] - dq[i], 0.0);
    }
    for (int i = 0; i < n; ++i) {
      if (!std::isfinite(lower[i])) continue;
      level_G_.row(row) = -basis_.row(i);
      level_h_[row++] = std::max(dq[i] - lower[i], 0.0);
    }
    if (G.rows() > 0) {
      level_G_.bottomRows(G.rows()).noalias() = G * basis_;
      level_h_.tail(G.rows()).noalias() = h - G * dq;
      level_h_.tail(G.rows()) = level_h_.tail(G.rows()).cwiseMax(0.0);
    }
    z_.resize(r);
    const int taken = row_qp_.solve(level_H_, level_c_, level_G_, level_h_, z_);
    if (taken < 0) return row_failure(taken);
    dq.noalias() += basis_ * z_;
    iterations += taken;
    outcomes.push_back({r, taken, std::chrono::duration<double, std::micro>(Clock::now() - start).count()});
  }
  return iterations;
}

bool StepKernel::unconstrained(Eigen::Ref<Eigen::VectorXd> dq) {
  cholesky_.compute(H_);
  if (cholesky_.info() != Eigen::Success) return false;
  dq = -c_;
  cholesky_.solveInPlace(dq);
  return true;
}

bool StepKernel::within(const Eigen::Ref<const Eigen::VectorXd>& q_next,
                        const Eigen::Ref<const Eigen::VectorXd>& velocity) const {
  // limit_violations' four tests, each false on an infinite limit as there.
  const double tolerance = limits_.tolerance;
  for (int i = 0; i < q_next.size(); ++i) {
    const double v_max = limits_.velocity[i];
    if (limits_.lower[i] - q_next[i] > tolerance || q_next[i] - limits_.upper[i] > tolerance ||
        -v_max - velocity[i] > tolerance || velocity[i] - v_max > tolerance) {
      return false;
    }
  }
  return true;
}

bool StepKernel::prioritized(const std::vector<std::vector<int>>& levels, double damping,
                             Eigen::VectorXd& free, Eigen::VectorXd& top_values) {
  const double eps = std::numeric_limits<double>::epsilon();
  const int n = static_cast<int>(H_.rows());
  // The closed form's lambda is sqrt(the QP's damping), squared again as there.
  const double lam = std::sqrt(damping), lam2 = lam * lam;
  free.setZero(n);
  basis_.setIdentity(n, n);
  const std::size_t last = levels.size() - 1;
  for (std::size_t k = 0; k < levels.size(); ++k) {
    const int r = static_cast<int>(basis_.cols());
    if (r == 0) continue;  // no freedom left: this level cannot move dq
    stack(levels[k], level_A_, level_b_);
    projected_.noalias() = level_A_ * basis_;
    residual_ = level_b_;
    residual_.noalias() -= level_A_ * free;
    const int m = static_cast<int>(projected_.rows());
    if (k == last) {
      // The last level's null space is not needed: its damped least squares from the
      // normal equations of the smaller side (step_checked).
      if (m <= r) {
        normal_.noalias() = projected_ * projected_.transpose();
        normal_.diagonal().array() += lam2;
        normal_cholesky_.compute(normal_);
        if (normal_cholesky_.info() != Eigen::Success) return false;
        level_step_.noalias() = projected_.transpose() * normal_cholesky_.solve(residual_);
      } else {
        normal_.noalias() = projected_.transpose() * projected_;
        normal_.diagonal().array() += lam2;
        normal_cholesky_.compute(normal_);
        if (normal_cholesky_.info() != Eigen::Success) return false;
        level_step_ = normal_cholesky_.solve(projected_.transpose() * residual_);
      }
    } else {
      // The truncated, damped pseudo-inverse through the level's SVD, whose null space
      // is the next level's freedom (NullSpaceChain, level_rank_tolerance).
      if (!svd_.compute(projected_, m, r, values_, &vt_, &u_)) return false;
      if (k == 0) top_values = values_;
      const double tolerance =
          std::max(static_cast<double>(m), static_cast<double>(n)) * eps * level_A_.norm();
      int rank = 0;
      for (Eigen::Index i = 0; i < values_.size(); ++i) rank += values_[i] > tolerance ? 1 : 0;
      gains_.resize(rank);
      for (int i = 0; i < rank; ++i) {
        const double x = values_[i];
        gains_[i] = lam2 > 0.0 ? x / (x * x + lam2) : 1.0 / x;
      }
      level_step_.noalias() =
          vt_.topRows(rank).transpose() *
          gains_.cwiseProduct(u_.leftCols(rank).transpose() * residual_);
      next_basis_.noalias() = basis_ * vt_.bottomRows(r - rank).transpose();
    }
    free.noalias() += basis_ * level_step_;
    if (k != last) basis_ = next_basis_;
  }
  return true;
}

bool StepKernel::report(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
                        const Eigen::Ref<const Eigen::VectorXd>& dq,
                        const std::vector<std::vector<int>>& levels, double damping,
                        StepReport& out) {
  const int n = static_cast<int>(q.size());
  out.free.resize(n);
  out.top_values.resize(0);
  if (levels.size() > 1 ? !prioritized(levels, damping, out.free, out.top_values)
                        : !unconstrained(out.free)) {
    return false;
  }
  out.free_velocity = out.free / dt;
  out.free_q_next = q + out.free;
  out.velocity_difference = (dq / dt - out.free_velocity).norm();
  out.within_limits = within(q + dq, dq / dt);
  out.free_within_limits = within(out.free_q_next, out.free_velocity);
  // AnswerErrors' table: r = e - J d per answer d in (0, dq, free); the predicted error
  // sums r^2 over the rows with a cost, the residual (W (J d - alpha e))^2 over all.
  answers_.col(0).setZero();
  answers_.col(1) = dq;
  answers_.col(2) = out.free;
  out.errors.resize(static_cast<Eigen::Index>(tasks_.size()), 3);
  out.residuals.resize(static_cast<Eigen::Index>(tasks_.size()), 3);
  int costed = 0;  // rows of stacked_ filled
  // The singularity report's Jacobian: the primary tasks' rows with a cost.
  primary_.assign(tasks_.size(), levels.empty() ? 1 : 0);
  if (!levels.empty()) {
    for (int k : levels[0]) primary_[k] = 1;
  }
  for (std::size_t k = 0; k < tasks_.size(); ++k) {
    const StepTask& task = tasks_[k];
    const int rows = static_cast<int>(task.error.size());
    auto images = images_.topRows(rows);
    if (task.frame_id >= 0) {
      images.noalias() = task.jacobian * answers_;
    } else if (task.frame_id == kPosture) {
      images = answers_;
    } else {
      images = task.jacobian.diagonal().asDiagonal() * answers_;
    }
    Eigen::RowVector3d error2 = Eigen::RowVector3d::Zero(), residual2 = Eigen::RowVector3d::Zero();
    for (int i = 0; i < rows; ++i) {
      const double w = task.cost[i];
      const Eigen::RowVector3d rest = task.error[i] - images.row(i).array();
      if (w > 0.0) error2 += rest.cwiseAbs2();
      residual2 += (w * (images.row(i).array() - task.gain * task.error[i])).matrix().cwiseAbs2();
      // The task's row of the stacked Jacobian, when it has a cost.
      if (w <= 0.0 || !primary_[k]) continue;
      auto stacked = stacked_.row(costed++);
      if (task.frame_id >= 0) {
        stacked = task.jacobian.row(i);
      } else {
        stacked.setZero();
        stacked[i] = task.frame_id == kPosture ? 1.0 : task.jacobian(i, i);
      }
    }
    out.errors.row(k) = error2.cwiseSqrt();
    out.residuals.row(k) = residual2;
  }
  if (!svd_.compute(stacked_, costed, static_cast<int>(stacked_.cols()), out.singular_values)) {
    out.singular_values.resize(0);
  }
  return true;
}

}  // namespace qpik
