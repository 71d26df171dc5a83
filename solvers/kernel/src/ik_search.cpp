#include "ik_search.hpp"

#include <pinocchio/spatial/explog.hpp>

#include <cmath>
#include <ctime>
#include <limits>
#include <vector>

namespace qpik {

double monotonic_seconds() {
  timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  return static_cast<double>(now.tv_sec) + 1e-9 * static_cast<double>(now.tv_nsec);
}

IKSearch::IKSearch(Arm& arm, IKSettings settings)
    : arm_(arm),
      s_(std::move(settings)),
      qp_(arm.dof()),
      rows_(s_.position_only ? 3 : 6),
      J_(6, arm.dof()),
      jacobian_(rows_, arm.dof()),
      H_(arm.dof(), arm.dof()),
      error_(rows_),
      c_(arm.dof()),
      y_lower_(arm.dof()),
      y_upper_(arm.dof()),
      y_(arm.dof()),
      q_next_(arm.dof()),
      probe_(arm.dof()) {}

bool IKSearch::next_attempt(Eigen::VectorXd& q, const Eigen::VectorXd& probe, bool turned,
                            const Restart& restart) {
  if (!turned && s_.turnable.size() > 0) {
    bool any = false;
    for (int i = 0; i < q.size(); ++i) {
      if (!s_.turnable[i]) continue;
      if (probe[i] <= s_.lower[i] + s_.at_limit || probe[i] >= s_.upper[i] - s_.at_limit) {
        any = true;
      }
    }
    if (any) {
      for (int i = 0; i < q.size(); ++i) {
        if (!s_.turnable[i]) continue;
        if (probe[i] <= s_.lower[i] + s_.at_limit) {
          q[i] = s_.upper[i];
        } else if (probe[i] >= s_.upper[i] - s_.at_limit) {
          q[i] = s_.lower[i];
        }
      }
      return true;
    }
  }
  restart(q);
  return false;
}

IKOutcome IKSearch::run(const Eigen::Ref<const Eigen::VectorXd>& q_start,
                        double squared_position_tolerance, double squared_orientation_tolerance,
                        double deadline, const Restart& restart, const IsClear& is_clear) {
  const int n = arm_.dof();
  const double inf = std::numeric_limits<double>::infinity();
  const double stall_threshold = s_.stall_ratio * s_.stall_ratio;
  Eigen::VectorXd q = q_start;
  IKOutcome best{"", q, inf, inf, 0};
  double best_squared = inf;
  IKOutcome colliding;
  double colliding_squared = inf;
  bool has_colliding = false;
  int iterations = 0, attempt = 0, stalled = 0;
  double previous = inf;
  std::vector<double> history;
  history.reserve(static_cast<std::size_t>(s_.max_attempt_iterations) + 1);
  bool turned = false;
  std::string status = "timeout";
  pinocchio::SE3 pose;
  Eigen::Matrix3d Jlog;
  const auto new_attempt = [&]() {
    attempt = stalled = 0;
    previous = inf;
    history.clear();
  };
  while (true) {
    arm_.pose_and_jacobian(q, s_.frame_id, pose, J_);
    iterations += 1;
    error_.head<3>() = s_.position_target - pose.translation();
    double squared_orientation = 0.0;
    if (s_.position_only) {
      jacobian_ = J_.topRows<3>();
    } else {
      const Eigen::Matrix3d E = s_.rotation_target * pose.rotation().transpose();
      error_.tail<3>() = pinocchio::log3(E);
      pinocchio::Jlog3(E, Jlog);
      jacobian_.topRows<3>() = J_.topRows<3>();
      jacobian_.bottomRows<3>().noalias() = Jlog * J_.bottomRows<3>();
      squared_orientation = error_.tail<3>().squaredNorm();
    }
    const double squared_position = error_.head<3>().squaredNorm();
    const double squared = squared_position + squared_orientation;
    if (squared < best_squared) {
      best_squared = squared;
      best.q = q;
      best.squared_position = squared_position;
      best.squared_orientation = squared_orientation;
    }
    if (squared_position <= squared_position_tolerance &&
        squared_orientation <= squared_orientation_tolerance) {
      if (!is_clear || is_clear(q)) {
        status = "converged";
        break;
      }
      // On target, but in collision: keep it, and look elsewhere.
      if (!has_colliding || squared < colliding_squared) {
        has_colliding = true;
        colliding_squared = squared;
        colliding.q = q;
        colliding.squared_position = squared_position;
        colliding.squared_orientation = squared_orientation;
      }
      if (monotonic_seconds() >= deadline) break;
      restart(q);
      turned = false;
      new_attempt();
      continue;
    }
    if (monotonic_seconds() >= deadline) break;
    stalled = squared > stall_threshold * previous ? stalled + 1 : 0;
    attempt += 1;
    history.push_back(squared);
    if (stalled >= s_.stall_iterations || attempt >= s_.max_attempt_iterations ||
        (attempt > s_.slow_after &&
         squared > s_.slow_factor_squared *
                       history[history.size() - 1 - static_cast<std::size_t>(s_.slow_window)])) {
      probe_ = q;
      turned = next_attempt(q, probe_, turned, restart);
      new_attempt();
      continue;
    }
    previous = squared;
    // min 1/2 |J_e dq - e|^2 + 1/2 lambda |dq|^2 over y = -dq, as position_ik.py.
    H_.noalias() = jacobian_.transpose() * jacobian_;
    H_.diagonal().array() += s_.lm_base + s_.lm_scale * squared;
    c_.noalias() = jacobian_.transpose() * error_;
    for (int i = 0; i < n; ++i) {
      y_lower_[i] = std::max(q[i] - s_.box_upper[i], -s_.max_step);
      y_upper_[i] = std::min(q[i] - s_.box_lower[i], s_.max_step);
    }
    if (qp_.solve(H_, c_, y_lower_, y_upper_, y_) < 0) {
      qp_.reset();
      turned = false;
      restart(q);
      new_attempt();
      continue;
    }
    if (-c_.dot(y_) < s_.min_promised_decrease * squared) {
      probe_ = q - y_;
      turned = next_attempt(q, probe_, turned, restart);
      new_attempt();
      continue;
    }
    q_next_ = q - y_;
    bool changed = false;
    for (int i = 0; i < n; ++i) {
      q[i] = std::min(std::max(q_next_[i], s_.lower[i]), s_.upper[i]);
      changed = changed || q[i] != q_next_[i];
    }
    if (s_.wrapped.size() > 0 && changed) {
      // A wrapped joint that left its range turns back by whole turns: the same pose.
      for (int i = 0; i < n; ++i) {
        if (!s_.wrapped[i]) continue;
        const double turns = std::ceil(std::max(q_next_[i] - s_.upper[i], 0.0) / s_.full_turn) -
                             std::ceil(std::max(s_.lower[i] - q_next_[i], 0.0) / s_.full_turn);
        q[i] = std::min(std::max(q_next_[i] - s_.full_turn * turns, s_.lower[i]), s_.upper[i]);
      }
    }
  }
  IKOutcome outcome;
  if (status != "converged" && has_colliding) {
    outcome = colliding;
    outcome.status = "collision";
  } else if (status != "converged") {
    outcome = best;
    outcome.status = status;
  } else {
    outcome.status = status;
    outcome.q = q;
    outcome.squared_position = error_.head<3>().squaredNorm();
    outcome.squared_orientation = s_.position_only ? 0.0 : error_.tail<3>().squaredNorm();
  }
  outcome.iterations = iterations;
  return outcome;
}

}  // namespace qpik
