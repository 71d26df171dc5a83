// The Python bindings of the compiled kernel (module qpik_kernel); the Python
// side that chooses and feeds it is qpik/solvers/kernel/__init__.py.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <nanobind/ndarray.h>

#include <optional>
#include <type_traits>

#include "arm.hpp"
#include "box_qp.hpp"
#include "ik_search.hpp"
#include "lapack.hpp"
#include "row_qp.hpp"
#include "step.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using Mask = Eigen::Matrix<bool, Eigen::Dynamic, 1>;

nb::tuple run_search(qpik::IKSearch& search, const Eigen::VectorXd& q, double position_tolerance2,
                     double orientation_tolerance2, double deadline, nb::callable restart,
                     std::optional<nb::callable> is_clear) {
  const qpik::IKSearch::Restart draw = [&restart](Eigen::VectorXd& out) {
    out = nb::cast<Eigen::VectorXd>(restart());
  };
  qpik::IKSearch::IsClear clear;
  if (is_clear) {
    clear = [&is_clear](const Eigen::VectorXd& at) {
      return nb::cast<bool>((*is_clear)(Eigen::VectorXd(at)));
    };
  }
  qpik::IKOutcome outcome =
      search.run(q, position_tolerance2, orientation_tolerance2, deadline, draw, clear);
  return nb::make_tuple(outcome.status, outcome.q, outcome.squared_position,
                        outcome.squared_orientation, outcome.iterations);
}

using RowMatrix4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
// numpy's order: a task's Jacobian is handed over C-contiguous, as the Python tasks make it.
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Hands a vector or matrix over to numpy without a copy: the array owns it
// (nanobind's copying return goes through numpy's Python-level copy, ~1 us an array).
template <class Matrix>
nb::object to_numpy(Matrix&& value) {
  using Plain = std::decay_t<Matrix>;
  auto* owned = new Plain(std::forward<Matrix>(value));
  nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<Plain*>(p); });
  if constexpr (Plain::ColsAtCompileTime == 1) {
    return nb::cast(nb::ndarray<nb::numpy, double, nb::ndim<1>>(
        owned->data(), {static_cast<std::size_t>(owned->size())}, owner));
  } else {
    static_assert(Plain::IsRowMajor, "numpy's C order");
    return nb::cast(nb::ndarray<nb::numpy, double, nb::ndim<2>>(
        owned->data(),
        {static_cast<std::size_t>(owned->rows()), static_cast<std::size_t>(owned->cols())},
        owner));
  }
}

// What step() returns instead of solving: the Python step takes over and
// decides (it raises the input errors with their field names, relaxes
// contradicting limits, recovers from a failed QP).
constexpr int kContradictingBounds = -3;
constexpr int kTaskMismatch = -4;

// A joint-space task's costs: one for every joint (0-d) or one each (n).
bool read_costs(nb::handle cost, qpik::StepTask& task, int n) {
  nb::ndarray<const double, nb::numpy, nb::c_contig> weights =
      nb::cast<nb::ndarray<const double, nb::numpy, nb::c_contig>>(cost);
  if (weights.ndim() == 0) {
    task.cost.setConstant(weights.data()[0]);
  } else if (weights.ndim() == 1 && static_cast<int>(weights.shape(0)) == n) {
    task.cost = Eigen::Map<const Eigen::VectorXd>(weights.data(), n);
  } else {
    return false;
  }
  return true;
}

// Reads one task's data from the Python task object: (target, cost, gain) by
// their public names. Returns false when they do not fit the kernel's task.
bool read_task(nb::handle source, qpik::StepTask& task, int n) {
  nb::object cost = source.attr("cost");
  task.gain = nb::cast<double>(source.attr("gain"));
  if (task.frame_id == qpik::kJointLimit) {
    task.margin = nb::cast<double>(source.attr("margin"));
    return read_costs(cost, task, n);
  }
  nb::object target = source.attr("target");
  if (task.frame_id >= 0) {
    task.target_pose = nb::cast<nb::DRef<const RowMatrix4>>(target);
    task.cost = nb::cast<nb::DRef<const Eigen::VectorXd>>(cost);
  } else {
    nb::ndarray<const double, nb::numpy, nb::c_contig> q_target =
        nb::cast<nb::ndarray<const double, nb::numpy, nb::c_contig>>(target);
    if (q_target.ndim() != 1 || static_cast<int>(q_target.shape(0)) != n) return false;
    task.target_q = Eigen::Map<const Eigen::VectorXd>(q_target.data(), n);
    return read_costs(cost, task, n);
  }
  return true;
}

// Per pair, whether the collision limit keeps its row (a list of bools).
nb::list kept_list(const std::vector<char>& kept) {
  nb::list out;
  for (char keep : kept) out.append(nb::bool_(keep != 0));
  return out;
}

// A compared step's report: ([free; free velocity; free q_next] (3 x n), velocity difference,
// errors, residuals, singular values or None, within limits, free within limits, the
// top level's singular values or None), errors and residuals per task a list over the
// answers (0, dq, free).
nb::object report_tuple(qpik::StepReport& report) {
  nb::list errors, residuals;
  for (Eigen::Index k = 0; k < report.errors.rows(); ++k) {
    errors.append(nb::make_tuple(report.errors(k, 0), report.errors(k, 1), report.errors(k, 2)));
    residuals.append(
        nb::make_tuple(report.residuals(k, 0), report.residuals(k, 1), report.residuals(k, 2)));
  }
  nb::object singular_values = nb::none();
  if (report.singular_values.size() > 0) {
    singular_values = to_numpy(Eigen::VectorXd(report.singular_values));
  }
  RowMatrix free(3, report.free.size());
  free.row(0) = report.free;
  free.row(1) = report.free_velocity;
  free.row(2) = report.free_q_next;
  return nb::make_tuple(to_numpy(std::move(free)), report.velocity_difference,
                        errors, residuals, singular_values, report.within_limits,
                        report.free_within_limits,
                        report.top_values.size() > 0
                            ? to_numpy(Eigen::VectorXd(report.top_values))
                            : nb::none());
}

// One step for the tasks (the Python objects, in the kernel's order). Returns
// (code, [dq; velocity; q_next] (3 x n), errors, jacobians, [lower; upper; each box
// limit's own lower and upper, the kernel's order] (2 x n with bounds given), report or
// None, cascade or None, damping, rows or None): code the
// QP's iterations, or negative when the Python step must decide (then the rest is None);
// a posture's Jacobian None (J = I); the report (report_tuple) when asked for and H is
// positive definite. `levels`: with several priority levels, each level's tasks'
// indices, highest first (None: one level). With `strict` the step is their cascade,
// and `cascade` is (per level (freedom, iterations, solve time [us]), the top level's
// singular values or None). With a damping `rule` (kind, first, second, floor:
// DampingRule's kind, then its scale and base or its epsilon and lambda_max) the
// damping is the rule's on the primary tasks and `damping` is ignored; the item after
// `cascade` is the damping used. With `face_speeds` (per FrameVelocityLimit the kernel
// was made with, rho v; inf: inactive) the QP has their rows too; with `collision`
// (frame_a, frame_b, point_a, point_b, normal, distance, gain, minimum_distance,
// recovery_speed, still: CollisionPairs) the collision limit's rows after them. `rows`
// is (G, h, kept: per pair whether it has a row, or None), or None without rows.
// Task kinds: frame_ids holds a frame id, kPosture (-1) or kJointLimit (-2) per task.
// With lower and upper given, the kernel computes no bounds (the configuration box is None).
nb::tuple step(qpik::StepKernel& kernel, const nb::DRef<const Eigen::VectorXd>& q, double dt,
               double damping, nb::sequence tasks,
               std::optional<nb::DRef<const Eigen::VectorXd>> lower,
               std::optional<nb::DRef<const Eigen::VectorXd>> upper,
               std::optional<nb::DRef<const Eigen::VectorXd>> velocity_previous, bool report,
               std::optional<std::vector<std::vector<int>>> levels, bool strict,
               std::optional<std::tuple<int, double, double, double>> rule,
               std::optional<std::vector<double>> face_speeds,
               std::optional<nb::tuple> collision) {
  std::vector<qpik::StepTask>& own = kernel.tasks();
  const int n = static_cast<int>(q.size());
  const nb::object none = nb::none();
  const auto decline = [&none](int code) {
    return nb::make_tuple(code, none, none, none, none, none, none, none, none);
  };
  if (nb::len(tasks) != own.size()) return decline(kTaskMismatch);
  for (std::size_t k = 0; k < own.size(); ++k) {
    try {
      if (!read_task(tasks[k], own[k], n)) return decline(kTaskMismatch);
    } catch (const nb::cast_error&) {
      return decline(kTaskMismatch);
    }
  }
  // Bounds given (the Python step intersected other box limits): used as they are.
  const bool given = lower && upper;
  if (given) {
    if (lower->size() != n || upper->size() != n) return decline(kTaskMismatch);
    kernel.lower = *lower;
    kernel.upper = *upper;
  } else {
    if (velocity_previous && velocity_previous->size() != n) return decline(kTaskMismatch);
    const Eigen::VectorXd previous = velocity_previous ? Eigen::VectorXd(*velocity_previous)
                                                       : Eigen::VectorXd();
    if (!kernel.bounds(q, dt, velocity_previous ? &previous : nullptr)) {
      return decline(kContradictingBounds);
    }
  }
  qpik::DampingRule damping_rule;
  if (rule) {
    damping_rule.kind = std::get<0>(*rule);
    if (damping_rule.kind == qpik::DampingRule::kErrorAdaptive) {
      damping_rule.scale = std::get<1>(*rule);
      damping_rule.base = std::get<2>(*rule);
    } else if (damping_rule.kind == qpik::DampingRule::kSingularValue) {
      damping_rule.epsilon = std::get<1>(*rule);
      damping_rule.lambda_max = std::get<2>(*rule);
    } else if (damping_rule.kind != qpik::DampingRule::kConstant) {
      return decline(kTaskMismatch);
    }
    damping_rule.floor = std::get<3>(*rule);
  }
  const auto known = [&own](const std::vector<int>& members) {
    for (int k : members) {
      if (k < 0 || k >= static_cast<int>(own.size())) return false;
    }
    return !members.empty();
  };
  const std::vector<std::vector<int>> no_levels;
  const std::vector<std::vector<int>>& grouped = levels ? *levels : no_levels;
  for (const std::vector<int>& level : grouped) {
    if (!known(level)) return decline(kTaskMismatch);
  }
  std::vector<int> primary;
  if (!grouped.empty()) {
    primary = grouped[0];
  } else {
    for (std::size_t k = 0; k < own.size(); ++k) primary.push_back(static_cast<int>(k));
  }
  nb::object rows = none;
  std::vector<char> kept;
  qpik::CollisionPairs pairs;
  if (collision) {
    try {
      const nb::tuple& given_pairs = *collision;
      if (nb::len(given_pairs) != 10) return decline(kTaskMismatch);
      pairs.frame_a = nb::cast<std::vector<int>>(given_pairs[0]);
      pairs.frame_b = nb::cast<std::vector<int>>(given_pairs[1]);
      using Points = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
      pairs.point_a = nb::cast<Points>(given_pairs[2]);
      pairs.point_b = nb::cast<Points>(given_pairs[3]);
      pairs.normal = nb::cast<Points>(given_pairs[4]);
      pairs.distance = nb::cast<Eigen::VectorXd>(given_pairs[5]);
      pairs.gain = nb::cast<double>(given_pairs[6]);
      pairs.minimum_distance = nb::cast<double>(given_pairs[7]);
      pairs.recovery_speed = nb::cast<double>(given_pairs[8]);
      pairs.still = nb::cast<double>(given_pairs[9]);
    } catch (const nb::cast_error&) {
      return decline(kTaskMismatch);
    }
    const std::size_t m = pairs.frame_a.size();
    if (pairs.frame_b.size() != m || static_cast<std::size_t>(pairs.point_a.rows()) != m ||
        static_cast<std::size_t>(pairs.point_b.rows()) != m ||
        static_cast<std::size_t>(pairs.normal.rows()) != m ||
        static_cast<std::size_t>(pairs.distance.size()) != m) {
      return decline(kTaskMismatch);
    }
    for (std::size_t i = 0; i < m; ++i) {
      if (pairs.frame_a[i] < 0 || pairs.frame_a[i] >= kernel.frames() ||
          pairs.frame_b[i] >= kernel.frames()) {
        return decline(kTaskMismatch);
      }
    }
  }
  kernel.rows(q, dt, face_speeds ? *face_speeds : std::vector<double>(),
              collision ? &pairs : nullptr, kept);
  Eigen::VectorXd dq(n);
  nb::object cascade = none;
  int iterations = 0;
  if (strict && grouped.size() > 1) {
    std::vector<qpik::LevelOutcome> outcomes;
    Eigen::VectorXd top_singular_values;
    iterations = kernel.solve_strict(q, kernel.lower, kernel.upper, damping_rule, damping,
                                     grouped, dq, outcomes, top_singular_values);
    if (iterations < 0) return decline(iterations);
    nb::list solved;
    for (const qpik::LevelOutcome& outcome : outcomes) {
      solved.append(nb::make_tuple(outcome.freedom, outcome.iterations, outcome.solve_time_us));
    }
    cascade = nb::make_tuple(
        solved, top_singular_values.size() > 0 ? to_numpy(std::move(top_singular_values)) : none);
  } else {
    iterations = kernel.solve(q, kernel.lower, kernel.upper, damping_rule, primary, damping, dq);
    if (iterations < 0) return decline(iterations);
  }
  nb::list errors, jacobians;
  for (const qpik::StepTask& task : own) {
    errors.append(to_numpy(Eigen::VectorXd(task.error)));
    jacobians.append(task.frame_id == qpik::kPosture ? none : to_numpy(RowMatrix(task.jacobian)));
  }
  nb::object reported = none;
  if (report) {
    qpik::StepReport numbers;
    if (kernel.report(q, dt, dq, grouped, damping, numbers)) reported = report_tuple(numbers);
  }
  // One array per block of rows, which Python unpacks into views: an array handed
  // over costs about 0.4 us, a view of one 0.1. numpy's dq / dt and q + dq, the same
  // operations to the bit.
  RowMatrix motion(3, n);
  motion.row(0) = dq;
  motion.row(1) = dq / dt;
  motion.row(2) = q + dq;
  RowMatrix bounds(2 + (given ? 0 : kernel.own_rows()), n);
  bounds.row(0) = kernel.lower;
  bounds.row(1) = kernel.upper;
  if (!given) bounds.bottomRows(kernel.own_rows()) = kernel.own;
  return nb::make_tuple(
      iterations, to_numpy(std::move(motion)), errors, jacobians, to_numpy(std::move(bounds)),
      reported, cascade, damping,
      kernel.G.rows() > 0 || collision
          ? nb::make_tuple(to_numpy(RowMatrix(kernel.G)), to_numpy(Eigen::VectorXd(kernel.h)),
                           collision ? nb::object(kept_list(kept)) : none)
          : rows);
}

using ConfigurationBox = std::optional<std::tuple<double, Eigen::VectorXd, Eigen::VectorXd>>;
// The robot's position limits, velocity limit and the tolerance of a reported violation.
using RobotLimitArgs = std::tuple<Eigen::VectorXd, Eigen::VectorXd, Eigen::VectorXd, double>;

// The kernel's box limits: configuration (gain, gain q_min, gain q_max), velocity v_max,
// acceleration a_max, braking (q_min + margin, q_max - margin, a_max).
using BrakingBox = std::optional<std::tuple<Eigen::VectorXd, Eigen::VectorXd, Eigen::VectorXd>>;
qpik::StepBoxes make_boxes(const ConfigurationBox& configuration,
                           const std::optional<Eigen::VectorXd>& velocity_limit,
                           const std::optional<Eigen::VectorXd>& acceleration_limit,
                           const BrakingBox& braking) {
  qpik::StepBoxes boxes;
  if (acceleration_limit) {
    boxes.acceleration = true;
    boxes.acceleration_limit = *acceleration_limit;
  }
  if (braking) {
    boxes.braking = true;
    std::tie(boxes.braking_lower, boxes.braking_upper, boxes.braking_acceleration) = *braking;
  }
  if (configuration) {
    boxes.configuration = true;
    boxes.gain = std::get<0>(*configuration);
    boxes.gain_lower = std::get<1>(*configuration);
    boxes.gain_upper = std::get<2>(*configuration);
  }
  if (velocity_limit) {
    boxes.velocity = true;
    boxes.velocity_limit = *velocity_limit;
  }
  return boxes;
}

}  // namespace

NB_MODULE(qpik_kernel, m) {
  m.doc() = "qpik's compiled step kernel (see qpik.solvers.kernel).";

  nb::class_<qpik::Arm>(m, "Arm")
      .def(nb::init<const std::string&, const Eigen::Matrix4d&>(), "model_text"_a,
           "transform_base_world"_a)
      .def_prop_ro("dof", &qpik::Arm::dof)
      .def(
          "pose_and_jacobian",
          [](qpik::Arm& arm, const Eigen::VectorXd& q, int frame_id) {
            pinocchio::SE3 pose;
            qpik::Matrix6x J(6, arm.dof());
            arm.pose_and_jacobian(q, frame_id, pose, J);
            return nb::make_tuple(Eigen::Matrix4d(pose.toHomogeneousMatrix()),
                                  Eigen::MatrixXd(J));
          },
          "q"_a, "frame_id"_a);

  nb::class_<qpik::BoxQP>(m, "BoxQP")
      .def(nb::init<int>(), "n"_a)
      .def(
          "solve",
          [](qpik::BoxQP& qp, const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
             const Eigen::VectorXd& lower, const Eigen::VectorXd& upper) {
            Eigen::VectorXd x(qp.size());
            const int iterations = qp.solve(H, c, lower, upper, x);
            return nb::make_tuple(x, iterations);
          },
          "H"_a, "c"_a, "lower"_a, "upper"_a)
      .def("reset", &qpik::BoxQP::reset);

  nb::class_<qpik::RowQP>(m, "RowQP")
      .def(nb::init<>())
      .def(
          "solve",
          [](qpik::RowQP& qp, const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
             const Eigen::MatrixXd& G, const Eigen::VectorXd& h) {
            Eigen::VectorXd x(H.rows());
            const int iterations = qp.solve(H, c, G, h, x);
            return nb::make_tuple(x, iterations);
          },
          "H"_a, "c"_a, "G"_a, "h"_a);

  nb::class_<qpik::IKSettings>(m, "IKSettings")
      .def(nb::init<>())
      .def_rw("frame_id", &qpik::IKSettings::frame_id)
      .def_rw("position_target", &qpik::IKSettings::position_target)
      .def_rw("rotation_target", &qpik::IKSettings::rotation_target)
      .def_rw("position_only", &qpik::IKSettings::position_only)
      .def_rw("lower", &qpik::IKSettings::lower)
      .def_rw("upper", &qpik::IKSettings::upper)
      .def_rw("box_lower", &qpik::IKSettings::box_lower)
      .def_rw("box_upper", &qpik::IKSettings::box_upper)
      .def_rw("max_step", &qpik::IKSettings::max_step)
      .def_rw("wrapped", &qpik::IKSettings::wrapped)
      .def_rw("turnable", &qpik::IKSettings::turnable)
      .def_rw("lm_base", &qpik::IKSettings::lm_base)
      .def_rw("lm_scale", &qpik::IKSettings::lm_scale)
      .def_rw("stall_iterations", &qpik::IKSettings::stall_iterations)
      .def_rw("stall_ratio", &qpik::IKSettings::stall_ratio)
      .def_rw("max_attempt_iterations", &qpik::IKSettings::max_attempt_iterations)
      .def_rw("slow_after", &qpik::IKSettings::slow_after)
      .def_rw("slow_window", &qpik::IKSettings::slow_window)
      .def_rw("slow_factor_squared", &qpik::IKSettings::slow_factor_squared)
      .def_rw("min_promised_decrease", &qpik::IKSettings::min_promised_decrease)
      .def_rw("at_limit", &qpik::IKSettings::at_limit)
      .def_rw("full_turn", &qpik::IKSettings::full_turn);

  nb::class_<qpik::IKSearch>(m, "IKSearch")
      .def(nb::init<qpik::Arm&, qpik::IKSettings>(), "arm"_a, "settings"_a,
           nb::keep_alive<1, 2>())
      .def("set_target", &qpik::IKSearch::set_target, "position"_a, "rotation"_a)
      .def("run", &run_search, "q"_a, "squared_position_tolerance"_a,
           "squared_orientation_tolerance"_a, "deadline"_a, "restart"_a,
           "is_clear"_a = nb::none());

  nb::class_<qpik::StepKernel>(m, "StepKernel")
      .def("__init__",
           [](qpik::StepKernel* self, qpik::Arm& arm, const std::vector<int>& frame_ids,
              const RobotLimitArgs& robot_limits, const ConfigurationBox& configuration,
              const std::optional<Eigen::VectorXd>& velocity_limit,
              const std::optional<Eigen::VectorXd>& acceleration_limit, const BrakingBox& braking,
              const std::vector<int>& speed_frames) {
             qpik::RobotLimits limits;
             std::tie(limits.lower, limits.upper, limits.velocity, limits.tolerance) = robot_limits;
             new (self) qpik::StepKernel(
                 arm, frame_ids, make_boxes(configuration, velocity_limit, acceleration_limit, braking),
                 std::move(limits), speed_frames);
           },
           "arm"_a, "frame_ids"_a, "robot_limits"_a, "configuration"_a = nb::none(),
           "velocity_limit"_a = nb::none(), "acceleration_limit"_a = nb::none(),
           "braking"_a = nb::none(), "speed_frames"_a = std::vector<int>(),
           nb::keep_alive<1, 2>())
      .def("step", &step, "q"_a, "dt"_a, "damping"_a, "tasks"_a, "lower"_a = nb::none(),
           "upper"_a = nb::none(), "velocity_previous"_a = nb::none(), "report"_a = false, "levels"_a = nb::none(),
           "strict"_a = false, "rule"_a = nb::none(), "face_speeds"_a = nb::none(),
           "collision"_a = nb::none())
      .def("reset", &qpik::StepKernel::reset);

  m.def("monotonic_seconds", &qpik::monotonic_seconds);
  // SciPy's exported dgesvd (a capsule of scipy.linalg.cython_lapack.__pyx_capi__).
  m.def(
      "use_dgesvd",
      [](nb::handle routine) {
        void* address = PyCapsule_GetPointer(routine.ptr(), PyCapsule_GetName(routine.ptr()));
        if (address == nullptr) throw nb::python_error();
        qpik::set_dgesvd(reinterpret_cast<qpik::Dgesvd*>(address));
      },
      "routine"_a);
}
