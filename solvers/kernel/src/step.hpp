// The step of DiffIK (qpik/solvers/diff_ik.py) for frame, posture and joint-limit
// tasks in C++: the tasks' errors and Jacobians,
//   H = sum_k (W_k J_k)^T (W_k J_k) + lambda I,   c = -sum_k (W_k J_k)^T (alpha_k W_k e_k),
// the bounds and rows, and the QP, weighted or as a strict cascade; and the numbers of
// the comparison and the reports. docs/formulation.md states the problem; the Python
// step is the reference that the tests hold this one equal to.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <vector>

#include "arm.hpp"
#include "box_qp.hpp"
#include "collision.hpp"
#include "lapack.hpp"
#include "row_qp.hpp"

namespace qpik {

// The task kinds besides a frame's pose (frame_id >= 0).
constexpr int kPosture = -1;
constexpr int kJointLimit = -2;

// One task of a step: a frame's pose (frame_id >= 0), the posture (kPosture) or the
// joint-limit bands (kJointLimit).
struct StepTask {
  int frame_id = kPosture;
  // Per step: a frame's target pose in the base frame (4x4) or the posture's
  // target configuration (n), the costs (diag W: 6 or n) and the gain alpha.
  Eigen::Matrix4d target_pose = Eigen::Matrix4d::Identity();
  Eigen::VectorXd target_q, cost;
  double gain = 1.0;
  double margin = 0.1;  // a joint-limit task's band, as a fraction of each range
  // What the step computed: e (k) and J (k x n); a posture's J is I and not written,
  // a joint-limit task's is diag(active).
  Eigen::VectorXd error;
  Eigen::MatrixXd jacobian;
};

// The box limits the kernel computes itself (qpik/solvers/limits), each optional,
// intersected: ConfigurationLimit's gain (q_min - q) <= dq <= gain (q_max - q),
// VelocityLimit's |dq| <= v_max dt, AccelerationLimit's
// |dq - v_prev dt| <= a_max dt^2 and BrakingLimit's room to stop before either limit,
// dq <= 2 D / (sqrt(1 + k D) + 1) with D the room left and k = 2 / (a_max dt^2).
struct StepBoxes {
  bool configuration = false;
  double gain = 1.0;
  Eigen::VectorXd gain_lower, gain_upper;  // gain q_min, gain q_max
  bool velocity = false;
  Eigen::VectorXd velocity_limit;
  bool acceleration = false;
  Eigen::VectorXd acceleration_limit;
  bool braking = false;
  Eigen::VectorXd braking_lower, braking_upper, braking_acceleration;  // q_min + m, q_max - m, a
};

// The robot's own limits: the joint-limit task's bands and what the comparison
// reports an answer breaking (qpik/solvers/comparison.py limit_violations).
struct RobotLimits {
  Eigen::VectorXd lower, upper, velocity;
  double tolerance = 0.0;  // violations up to this are not reported
};

// The numbers of a compared step's reports, for the answers 0, dq and the
// pseudo-inverse's dq (the columns of qpik/solvers/levels.py AnswerErrors).
struct StepReport {
  Eigen::VectorXd free, free_velocity, free_q_next;  // the pseudo-inverse answer
  double velocity_difference = 0.0;                   // ||dq / dt - free / dt||
  // Per task and answer: ||e - J dq|| over the rows with a cost, ||W (J dq - alpha e)||^2.
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> errors, residuals;
  // The primary tasks' stacked Jacobian's singular values over the rows with a cost
  // (descending).
  Eigen::VectorXd singular_values;
  // Whether q + dq and dq / dt stay within the robot's limits, to their tolerance.
  bool within_limits = true, free_within_limits = true;
  // With several levels: the top level's weighted Jacobian's singular values (from the
  // recursion's SVD of it), else empty.
  Eigen::VectorXd top_values;
};

// The damping rule of a step (qpik/solvers/damping.py), from its primary residual
// (A_0, b_0): a constant, lambda = base + scale ||b_0||^2, or the closed-form
// rule on sigma_min(A_0), lambda = lambda_max^2 (1 - (sigma_min / epsilon)^2) below
// epsilon; at least `floor` (DiffIK's MIN_DAMPING).
struct DampingRule {
  enum Kind { kConstant = 0, kErrorAdaptive = 1, kSingularValue = 2 };
  int kind = kConstant;
  double scale = 0.0, base = 0.0;          // kErrorAdaptive
  double epsilon = 0.0, lambda_max = 0.0;  // kSingularValue
  double floor = 0.0;
};

// One level of a strict cascade as solved: the variables it could move (n at
// the top, 0: no freedom left), its QP's iterations and time.
struct LevelOutcome {
  int freedom = 0;
  int iterations = 0;
  double solve_time_us = 0.0;
};

class StepKernel {
 public:
  // frame_ids: per task, a frame id, kPosture or kJointLimit; speed_frames: per
  // FrameVelocityLimit, its frame's id.
  StepKernel(Arm& arm, const std::vector<int>& frame_ids, StepBoxes boxes, RobotLimits limits,
             std::vector<int> speed_frames = {});

  // The row limits' rows G dq <= h at (q, dt): FrameVelocityLimit's
  // a_i^T J_v dq <= rho v dt for the dodecahedron's 12 face normals a_i
  // (frame_velocity_limit.py), per limit whose face speed rho v is finite.
  // With `pairs`, the collision limit's rows follow, one per pair kept:
  // g = [n; (p_a - o_a) x n]^T J_a - [n; (p_b - o_b) x n]^T J_b (no second term for an
  // obstacle), h = max(gain (d - d_min), -recovery_speed dt); `kept` says which.
  void rows(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
            const std::vector<double>& face_speeds, const CollisionPairs* pairs,
            std::vector<char>& kept);
  Eigen::MatrixXd G;  // (12 per active limit, n), then the pairs'; none: the box QP
  Eigen::VectorXd h;

  std::vector<StepTask>& tasks() { return tasks_; }

  // Fills each task's error and Jacobian at q, builds the QP and solves it
  // within [lower, upper]; returns the QP's iterations (negative: it failed,
  // see BoxQP::solve) and writes dq.
  // With a damping rule, the damping is the rule's on the primary tasks (top) and is
  // written to `damping`. Failures: BoxQP's -1 and -2, -5 an SVD failed, -6 the row
  // QP's working rows were dependent, -7 no point meets every row and bound.
  int solve(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::Ref<const Eigen::VectorXd>& lower,
            const Eigen::Ref<const Eigen::VectorXd>& upper, const DampingRule& rule,
            const std::vector<int>& top, double& damping, Eigen::Ref<Eigen::VectorXd> dq);

  // The strict cascade (qpik/solvers/priorities.py solve_strict) of the levels, each
  // its tasks' indices, highest first: the top level's QP within [lower, upper], then
  // each lower one in the higher ones' null space with the bounds as rows. Returns the
  // iterations summed (negative: a QP or an SVD failed), writes dq, one outcome per
  // level and the top level's weighted Jacobian's singular values.
  int solve_strict(const Eigen::Ref<const Eigen::VectorXd>& q,
                   const Eigen::Ref<const Eigen::VectorXd>& lower,
                   const Eigen::Ref<const Eigen::VectorXd>& upper, const DampingRule& rule,
                   double& damping, const std::vector<std::vector<int>>& levels,
                   Eigen::Ref<Eigen::VectorXd> dq,
                   std::vector<LevelOutcome>& outcomes, Eigen::VectorXd& top_singular_values);

  // The boxes at (q, dt) and the previous velocity (null: at rest): `own` each box
  // limit's own box, as rows (lower, upper) in the order configuration, velocity,
  // acceleration, braking (those present), lower/upper the intersection. Returns
  // false when they contradict each other on a joint (the Python step relaxes them).
  bool bounds(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
              const Eigen::VectorXd* velocity_previous);
  int own_rows() const;  // the rows of `own`
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> own;

  // The damping of the step whose tasks were last evaluated: `given` for a constant
  // rule, else the rule on the primary residual of the tasks `top` (at least its floor).
  // False when the SVD it needs failed.
  bool damping(const DampingRule& rule, const std::vector<int>& top, double given, double& out);

  const StepBoxes& boxes() const { return boxes_; }
  int frames() const { return arm_.frames(); }
  Eigen::VectorXd lower, upper;

  // The unconstrained minimiser of the last solve's objective, -H^-1 c: with one priority
  // level, the damped pseudo-inverse answer the step is compared with. False when H
  // is not positive definite.
  bool unconstrained(Eigen::Ref<Eigen::VectorXd> dq);

  // The closed-form answer to the levels (each its tasks' indices, highest first) of the
  // last evaluation: the recursive null-space projection of closed_form.prioritized_dq,
  // damped by sqrt(damping), its last level by the normal equations. Writes the top
  // level's singular values; false when an SVD or a Cholesky failed.
  bool prioritized(const std::vector<std::vector<int>>& levels, double damping,
                   Eigen::VectorXd& free, Eigen::VectorXd& top_values);

  // The reports of the last solve's answer dq at (q, dt) against the pseudo-inverse's:
  // with one level (`levels` empty) the unconstrained minimiser of the solve's objective,
  // else prioritized(). False when that answer could not be computed.
  bool report(const Eigen::Ref<const Eigen::VectorXd>& q, double dt,
              const Eigen::Ref<const Eigen::VectorXd>& dq,
              const std::vector<std::vector<int>>& levels, double damping, StepReport& out);

  void reset() {
    qp_.reset();
    row_qp_.reset();
  }

 private:
  Arm& arm_;
  std::vector<StepTask> tasks_;
  StepBoxes boxes_;
  RobotLimits limits_;
  BoxQP qp_;
  pinocchio::SE3 pose_;
  Matrix6x J_;
  Eigen::Matrix<double, 6, Eigen::Dynamic> A_;  // a frame task's W J
  Eigen::MatrixXd H_;
  Eigen::VectorXd c_;
  Eigen::LLT<Eigen::MatrixXd> cholesky_;  // sized once, for unconstrained()
  // For report(): the answers as columns (n x 3), their images J D, and the
  // tasks' rows with a cost stacked on top (as the singularity report stacks them).
  Eigen::Matrix<double, Eigen::Dynamic, 3> answers_;
  Eigen::Matrix<double, Eigen::Dynamic, 3> images_;
  Eigen::MatrixXd stacked_;
  SingularValues svd_;

  // Each task's error and Jacobian at q.
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q);
  // H_ and c_ of the weighted QP of the tasks `members` (their last evaluation).
  void objective(const std::vector<int>& members, double damping);
  // The stacked residual (A, b) = (W J, alpha W e) of the tasks `members`.
  void stack(const std::vector<int>& members, Eigen::MatrixXd& A, Eigen::VectorXd& b) const;

  std::vector<int> speed_frames_;
  // rows(): each distinct link's pose and Jacobian at this q, by frame id.
  std::vector<int> link_frames_;
  std::vector<pinocchio::SE3> link_poses_;
  std::vector<Matrix6x> link_jacobians_;
  Eigen::MatrixXd pair_rows_;
  // What each row of G stands for (a speed limit's face, a pair's two geometries): the
  // row QP finds its last working rows by these when pairs come and go.
  std::vector<long long> row_keys_;
  // The index of the frame's entry in link_frames_, computing it on first use.
  int link(int frame_id);
  Eigen::Matrix<double, 12, 3> normals_;  // the dodecahedron's unit face normals

  // The strict cascade's buffers (sized when the levels' sizes change).
  std::vector<int> everyone_;
  RowQP row_qp_;
  Eigen::MatrixXd basis_, next_basis_, projected_, level_A_, vt_, level_H_, level_G_;
  Eigen::VectorXd level_b_, values_, level_c_, level_h_, residual_, z_;
  Eigen::MatrixXd u_, normal_;  // prioritized(): a level's U, its normal equations
  Eigen::LLT<Eigen::MatrixXd> normal_cholesky_;
  Eigen::VectorXd gains_, level_step_;
  std::vector<char> primary_;  // report(): whether each task is a primary one

  bool within(const Eigen::Ref<const Eigen::VectorXd>& q_next,
              const Eigen::Ref<const Eigen::VectorXd>& velocity) const;
};

}  // namespace qpik
