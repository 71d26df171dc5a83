// The Python bindings of the compiled kernel (module qpik_kernel); the Python
// side that chooses and feeds it is qpik/solvers/kernel/__init__.py.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <nanobind/ndarray.h>

#include <coal/shape/geometric_shapes.h>

#include <optional>
#include <type_traits>

#include "arm.hpp"
#include "box_qp.hpp"
#include "collision.hpp"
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
// The true distances after the step break the floor its rows promised: the Python
// step shortens it (CollisionLimit.verify).
constexpr int kShortened = -8;

// A coal shape from (kind, numbers): "sphere" (radius), "box" (half sides), "capsule"
// and "cylinder" (radius, half length), "halfspace" (normal, offset), "hull" (the
// mesh's vertices, one a row: qhull's hull of them, as robots/urdf_collision.py builds it).
std::shared_ptr<coal::CollisionGeometry> make_shape(const std::string& kind,
                                                    const RowMatrix& numbers) {
  const auto at = [&numbers](Eigen::Index i) { return numbers.data()[i]; };
  const Eigen::Index size = numbers.size();
  if (kind == "sphere" && size == 1) return std::make_shared<coal::Sphere>(at(0));
  // the full lengths that coal halves again: twice a half is exact
  if (kind == "box" && size == 3) {
    return std::make_shared<coal::Box>(2 * at(0), 2 * at(1), 2 * at(2));
  }
  if (kind == "capsule" && size == 2) return std::make_shared<coal::Capsule>(at(0), 2 * at(1));
  if (kind == "cylinder" && size == 2) return std::make_shared<coal::Cylinder>(at(0), 2 * at(1));
  if (kind == "halfspace" && size == 4) {
    return std::make_shared<coal::Halfspace>(coal::Vec3s(at(0), at(1), at(2)), at(3));
  }
  if (kind == "hull" && numbers.cols() == 3 && numbers.rows() >= 4) {
    auto points = std::make_shared<std::vector<coal::Vec3s>>();
    for (Eigen::Index i = 0; i < numbers.rows(); ++i) points->push_back(numbers.row(i).transpose());
    return std::shared_ptr<coal::CollisionGeometry>(coal::ConvexBase::convexHull(
        points, static_cast<unsigned int>(points->size()), false, "Qt"));
  }
  throw nb::value_error(("not a shape the kernel builds: " + kind).c_str());
}

pinocchio::SE3 to_se3(const Eigen::Matrix4d& pose) {
  return pinocchio::SE3(pose.topLeftCorner<3, 3>(), pose.topRightCorner<3, 1>());
}

// (geometry a, other: b's geometry or -1 - obstacle, distance, point a, point b, normal) of
// measured pairs, the points and normal (m, 3) in the base frame.
nb::tuple pairs_tuple(const qpik::CollisionPairs& pairs) {
  return nb::make_tuple(pairs.geometry_a, pairs.other, to_numpy(Eigen::VectorXd(pairs.distance)),
                        to_numpy(qpik::Points3(pairs.point_a)), to_numpy(qpik::Points3(pairs.point_b)),
                        to_numpy(qpik::Points3(pairs.normal)));
}

// The collision limit a step's rows come from: its scene and settings (CollisionLimit).
struct CollisionSettings {
  qpik::CollisionScene* scene = nullptr;
  double detection_distance = 0.0;
  bool self_collision = true;
  double verify_margin = 0.0, verify_slack = 0.0;
};

// Whether the distances at q + dq keep every link pair at least at min(d, d_min) - slack,
// d its rows' closest at q, or at d_min - slack (CollisionLimit.verify's first try): a
// query cut off at d_min, made only when a kept row predicts its pair within the margin
// of d_min.
bool verified(const CollisionSettings& settings, const qpik::CollisionPairs& pairs,
              const std::vector<char>& kept, const Eigen::MatrixXd& G, Eigen::Index first_row,
              const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::VectorXd& dq,
              qpik::CollisionPairs& after) {
  const double d_min = pairs.minimum_distance;
  double predicted = std::numeric_limits<double>::infinity();
  Eigen::Index row = first_row;
  for (std::size_t i = 0; i < kept.size(); ++i) {
    if (!kept[i]) continue;
    predicted = std::min(predicted, pairs.distance[static_cast<Eigen::Index>(i)] - G.row(row++).dot(dq));
  }
  if (row == first_row || predicted >= d_min + settings.verify_margin) return true;
  // the floors, per (link, link or obstacle) of the rows' pairs
  std::vector<std::tuple<int, int, double>> floors;
  const auto floor_of = [&floors, d_min](int a, int b) -> double& {
    for (auto& [fa, fb, floor] : floors) {
      if (fa == a && fb == b) return floor;
    }
    floors.emplace_back(a, b, d_min);
    return std::get<2>(floors.back());
  };
  for (std::size_t i = 0; i < kept.size(); ++i) {
    if (!kept[i]) continue;
    double& floor = floor_of(pairs.frame_a[i], settings.scene->side_key(pairs, static_cast<int>(i)));
    floor = std::min(floor, pairs.distance[static_cast<Eigen::Index>(i)]);
  }
  settings.scene->measure(q + dq, d_min, false, settings.self_collision, after);
  for (Eigen::Index i = 0; i < after.distance.size(); ++i) {
    const double d = after.distance[i];
    const double floor = floor_of(after.frame_a[static_cast<std::size_t>(i)],
                                  settings.scene->side_key(after, static_cast<int>(i)));
    if (!(d >= floor - settings.verify_slack || d >= d_min - settings.verify_slack)) return false;
  }
  return true;
}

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
// (scene, gain, minimum_distance, recovery_speed, still, detection_distance,
// self_collision, verify_margin, verify_slack: a CollisionLimit's) the kernel measures
// the scene's pairs within the detection distance at q, the collision limit's rows
// follow, and the answer is checked against the true distances (CollisionLimit.verify;
// kShortened when they break it). `rows` is (G, h, kept: per pair whether it has a row,
// pairs: pairs_tuple of the pairs measured) with `collision` (else the last two None),
// or None without rows.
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
  CollisionSettings settings;
  if (collision) {
    try {
      const nb::tuple& limit = *collision;
      if (nb::len(limit) != 9) return decline(kTaskMismatch);
      settings.scene = nb::cast<qpik::CollisionScene*>(limit[0]);
      pairs.gain = nb::cast<double>(limit[1]);
      pairs.minimum_distance = nb::cast<double>(limit[2]);
      pairs.recovery_speed = nb::cast<double>(limit[3]);
      pairs.still = nb::cast<double>(limit[4]);
      settings.detection_distance = nb::cast<double>(limit[5]);
      settings.self_collision = nb::cast<bool>(limit[6]);
      settings.verify_margin = nb::cast<double>(limit[7]);
      settings.verify_slack = nb::cast<double>(limit[8]);
    } catch (const nb::cast_error&) {
      return decline(kTaskMismatch);
    }
    if (settings.scene == nullptr) return decline(kTaskMismatch);
    // The pairs within the detection distance at q, every geometry pair: the rows' pairs.
    settings.scene->measure(q, settings.detection_distance, true, settings.self_collision, pairs);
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
  if (collision) {
    qpik::CollisionPairs after;
    const Eigen::Index first_row = kernel.G.rows() - std::count(kept.begin(), kept.end(), 1);
    if (!verified(settings, pairs, kept, kernel.G, first_row, q, dq, after)) {
      return decline(kShortened);
    }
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
                           collision ? nb::object(kept_list(kept)) : none,
                           collision ? nb::object(pairs_tuple(pairs)) : none)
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
          "H"_a, "c"_a, "G"_a, "h"_a)
      .def(
          "solve_bounded",
          [](qpik::RowQP& qp, const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
             const Eigen::VectorXd& lower, const Eigen::VectorXd& upper, const Eigen::MatrixXd& G,
             const Eigen::VectorXd& h) {
            Eigen::VectorXd x(H.rows());
            const int iterations = qp.solve(H, c, lower, upper, G, h, x);
            return nb::make_tuple(x, iterations);
          },
          "H"_a, "c"_a, "lower"_a, "upper"_a, "G"_a, "h"_a);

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

  // geometries: per geometry (kind, numbers: make_shape), joint, placement in the joint
  // (4x4), link (GeometryBounds.link_of), the link's frame id, ball centre in the joint,
  // bounding and inscribed radius; first, second, group: the self-collision geometry
  // pairs and each one's link pair.
  nb::class_<qpik::CollisionScene>(m, "CollisionScene")
      .def("__init__",
           [](qpik::CollisionScene* self, const qpik::Arm& arm, nb::sequence geometries,
              std::vector<int> first, std::vector<int> second, std::vector<int> group,
              int link_count, bool base_is_world, const Eigen::Matrix4d& transform_base_world) {
             std::vector<qpik::RobotGeometry> made;
             const int joints = static_cast<int>(arm.model().njoints);
             for (nb::handle item : geometries) {
               nb::tuple given = nb::cast<nb::tuple>(item);
               if (nb::len(given) != 9) throw nb::value_error("a geometry is 9 items");
               qpik::RobotGeometry geometry;
               geometry.shape =
                   make_shape(nb::cast<std::string>(given[0]), nb::cast<RowMatrix>(given[1]));
               geometry.joint = nb::cast<int>(given[2]);
               geometry.placement = to_se3(nb::cast<Eigen::Matrix4d>(given[3]));
               geometry.link = nb::cast<int>(given[4]);
               geometry.frame = nb::cast<int>(given[5]);
               geometry.centre = nb::cast<Eigen::Vector3d>(given[6]);
               geometry.radius = nb::cast<double>(given[7]);
               geometry.inner = nb::cast<double>(given[8]);
               if (geometry.joint < 0 || geometry.joint >= joints || geometry.link < 0 ||
                   geometry.link >= link_count || geometry.frame < 0 ||
                   geometry.frame >= arm.frames()) {
                 throw nb::value_error("a geometry's joint, link or frame is out of range");
               }
               made.push_back(std::move(geometry));
             }
             const int count = static_cast<int>(made.size());
             if (second.size() != first.size() || group.size() != first.size()) {
               throw nb::value_error("first, second and group differ in length");
             }
             for (std::size_t k = 0; k < first.size(); ++k) {
               if (first[k] < 0 || first[k] >= count || second[k] < 0 || second[k] >= count ||
                   group[k] < 0) {
                 throw nb::value_error("a geometry pair is out of range");
               }
             }
             new (self) qpik::CollisionScene(arm, std::move(made), std::move(first),
                                             std::move(second), std::move(group), link_count,
                                             base_is_world, transform_base_world);
           },
           "arm"_a, "geometries"_a, "first"_a, "second"_a, "group"_a, "link_count"_a,
           "base_is_world"_a, "transform_base_world"_a, nb::keep_alive<1, 2>())
      // obstacles: per obstacle (kind, numbers, placement in the world (4x4), the rotation,
      // offset, outer and inner half extents and swell of its bounds (ObstacleBounds), key:
      // the index of the first obstacle of its label).
      .def(
          "set_obstacles",
          [](qpik::CollisionScene& scene, nb::sequence obstacles) {
            std::vector<qpik::SceneObstacle> made;
            for (nb::handle item : obstacles) {
              nb::tuple given = nb::cast<nb::tuple>(item);
              if (nb::len(given) != 9) throw nb::value_error("an obstacle is 9 items");
              qpik::SceneObstacle obstacle;
              obstacle.shape =
                  make_shape(nb::cast<std::string>(given[0]), nb::cast<RowMatrix>(given[1]));
              obstacle.placement = to_se3(nb::cast<Eigen::Matrix4d>(given[2]));
              obstacle.rotation = nb::cast<Eigen::Matrix3d>(given[3]);
              obstacle.offset = nb::cast<Eigen::Vector3d>(given[4]);
              obstacle.outer = nb::cast<Eigen::Vector3d>(given[5]);
              obstacle.inner = nb::cast<Eigen::Vector3d>(given[6]);
              obstacle.swell = nb::cast<double>(given[7]);
              obstacle.key = nb::cast<int>(given[8]);
              made.push_back(std::move(obstacle));
            }
            scene.set_obstacles(std::move(made));
          },
          "obstacles"_a)
      .def(
          "distances",
          [](qpik::CollisionScene& scene, const Eigen::VectorXd& q, double max_distance,
             bool per_geometry, bool self_collision) {
            if (q.size() != scene.dof()) throw nb::value_error("q has the wrong size");
            qpik::CollisionPairs pairs;
            scene.measure(q, max_distance, per_geometry, self_collision, pairs);
            return pairs_tuple(pairs);
          },
          "q"_a, "max_distance"_a, "per_geometry"_a, "self_collision"_a);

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
