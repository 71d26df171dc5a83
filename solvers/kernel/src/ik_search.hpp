// solve_ik's search (qpik/solvers/position_ik.py, _Search.run) in C++: one
// kinematics call and one box QP per iteration, the restarts, the turn-over
// rule and the deadline. position_ik.py states the method and its constants;
// this file follows it line for line, so that both take the same decisions.
#pragma once

#include <Eigen/Core>
#include <functional>
#include <string>

#include "arm.hpp"
#include "box_qp.hpp"

namespace qpik {

struct IKSettings {
  int frame_id = 0;
  Eigen::Vector3d position_target = Eigen::Vector3d::Zero();
  Eigen::Matrix3d rotation_target = Eigen::Matrix3d::Identity();
  bool position_only = false;
  Eigen::VectorXd lower, upper;          // the joint limits
  Eigen::VectorXd box_lower, box_upper;  // the QP's: +-inf for a wrapped joint
  double max_step = 0.5;
  Eigen::Matrix<bool, Eigen::Dynamic, 1> wrapped, turnable;  // empty: none
  double lm_base = 1e-10, lm_scale = 1e-3;
  // position_ik.py's constants, passed in so that one definition holds.
  int stall_iterations = 3;
  double stall_ratio = 0.9;
  int max_attempt_iterations = 20;
  int slow_after = 8, slow_window = 6;
  double slow_factor_squared = 0.25;
  double min_promised_decrease = 0.2;
  double at_limit = 1e-7;
  double full_turn = 0.0;
};

struct IKOutcome {
  std::string status;  // "converged", "timeout" or "collision"
  Eigen::VectorXd q;
  double squared_position = 0.0, squared_orientation = 0.0;
  int iterations = 0;
};

// Seconds on CLOCK_MONOTONIC, the clock of Python's time.perf_counter.
double monotonic_seconds();

class IKSearch {
 public:
  // restart(q) writes a configuration drawn within the limits into q (the
  // caller's generator, so that a seeded search draws what the Python one
  // does); is_clear(q), when set, says whether q keeps the bodies apart.
  using Restart = std::function<void(Eigen::VectorXd&)>;
  using IsClear = std::function<bool(const Eigen::VectorXd&)>;

  IKSearch(Arm& arm, IKSettings settings);

  // The target of the next runs (a search is made once per robot, frame and
  // settings, and reused with each call's target).
  void set_target(const Eigen::Vector3d& position, const Eigen::Matrix3d& rotation) {
    s_.position_target = position;
    s_.rotation_target = rotation;
    qp_.reset();
  }

  IKOutcome run(const Eigen::Ref<const Eigen::VectorXd>& q, double squared_position_tolerance,
                double squared_orientation_tolerance, double deadline, const Restart& restart,
                const IsClear& is_clear);

 private:
  // Where the next attempt starts: q turned over (judged on probe) unless the
  // attempt given up was one, else a random restart. Writes q; returns turned.
  bool next_attempt(Eigen::VectorXd& q, const Eigen::VectorXd& probe, bool turned,
                    const Restart& restart);

  Arm& arm_;
  IKSettings s_;
  BoxQP qp_;
  int rows_;
  Matrix6x J_;
  Eigen::MatrixXd jacobian_, H_;
  Eigen::VectorXd error_, c_, y_lower_, y_upper_, y_, q_next_, probe_;
};

}  // namespace qpik
