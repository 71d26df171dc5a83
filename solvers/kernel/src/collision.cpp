#include "collision.hpp"

#include <pinocchio/algorithm/kinematics.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

namespace qpik {

namespace {

// robots/broad_phase.py's SLACK and FEW: how far past a bound a pair is still measured
// [m], and up to how many candidates pass on unrefined.
constexpr double kSlack = 1e-4;
constexpr std::size_t kFew = 8;

// limit^2 where limit >= 0, else -1: for a length x, x <= limit iff x^2 <= that.
double squared_limit(double limit) { return limit >= 0.0 ? limit * limit : -1.0; }

}  // namespace

CollisionScene::CollisionScene(const Arm& arm, std::vector<RobotGeometry> geometries,
                               std::vector<int> first, std::vector<int> second,
                               std::vector<int> group, int link_count, bool base_is_world,
                               const Eigen::Matrix4d& transform_base_world)
    : model_(arm.model()),
      data_(arm.model()),
      geometries_(std::move(geometries)),
      first_(std::move(first)),
      second_(std::move(second)),
      group_(std::move(group)),
      link_count_(link_count),
      base_is_world_(base_is_world),
      base_world_(transform_base_world.topLeftCorner<3, 3>(),
                  transform_base_world.topRightCorner<3, 1>()) {
  for (int g : group_) group_count_ = std::max(group_count_, g + 1);
  radius_sum_.resize(first_.size());
  inner_sum_.resize(first_.size());
  for (std::size_t k = 0; k < first_.size(); ++k) {
    radius_sum_[k] = geometries_[first_[k]].radius + geometries_[second_[k]].radius;
    inner_sum_[k] = geometries_[first_[k]].inner + geometries_[second_[k]].inner;
  }
  placements_.resize(geometries_.size());
  centres_.resize(static_cast<Eigen::Index>(geometries_.size()), 3);
}

void CollisionScene::set_obstacles(std::vector<SceneObstacle> obstacles) {
  obstacles_ = std::move(obstacles);
  obstacle_limit_set_ = false;
}

int CollisionScene::side_key(const CollisionPairs& pairs, int i) const {
  const int other = pairs.other[static_cast<std::size_t>(i)];
  return other >= 0 ? pairs.frame_b[static_cast<std::size_t>(i)]
                    : -1 - obstacles_[static_cast<std::size_t>(-1 - other)].key;
}

void CollisionScene::measure(const Eigen::Ref<const Eigen::VectorXd>& q, double max_distance,
                             bool per_geometry, bool self_collision, CollisionPairs& out) {
  pinocchio::forwardKinematics(model_, data_, q);
  for (std::size_t g = 0; g < geometries_.size(); ++g) {
    const RobotGeometry& geometry = geometries_[g];
    const pinocchio::SE3& joint = data_.oMi[static_cast<std::size_t>(geometry.joint)];
    placements_[g] = joint * geometry.placement;  // pinocchio.updateGeometryPlacements
    centres_.row(static_cast<Eigen::Index>(g)) = joint.act(geometry.centre).transpose();
  }
  found_.clear();
  if (self_collision && !first_.empty()) measure_self(max_distance, per_geometry);
  if (!obstacles_.empty()) measure_obstacles(max_distance, per_geometry);
  const Eigen::Index m = static_cast<Eigen::Index>(found_.size());
  out.frame_a.resize(found_.size());
  out.frame_b.resize(found_.size());
  out.geometry_a.resize(found_.size());
  out.other.resize(found_.size());
  out.point_a.resize(m, 3);
  out.point_b.resize(m, 3);
  out.normal.resize(m, 3);
  out.distance.resize(m);
  const Eigen::Matrix3d& R = base_world_.rotation();
  const Eigen::Vector3d& t = base_world_.translation();
  for (Eigen::Index i = 0; i < m; ++i) {
    const Found& found = found_[static_cast<std::size_t>(i)];
    out.geometry_a[i] = found.geometry_a;
    out.other[i] = found.other;
    out.frame_a[i] = geometries_[found.geometry_a].frame;
    out.frame_b[i] = found.other >= 0 ? geometries_[found.other].frame : -1;
    out.distance[i] = found.distance;
    if (base_is_world_) {  // the points are in the base frame already
      out.point_a.row(i) = found.point_a.transpose();
      out.point_b.row(i) = found.point_b.transpose();
      out.normal.row(i) = found.normal.transpose();
    } else {
      out.point_a.row(i) = (R * found.point_a + t).transpose();
      out.point_b.row(i) = (R * found.point_b + t).transpose();
      out.normal.row(i) = (R * found.normal).transpose();
    }
  }
}

void CollisionScene::measure_self(double max_distance, bool per_geometry) {
  const std::size_t count = first_.size();
  if (!limit_set_ || max_distance != limit_key_) {  // a limit's max_distance stays: once
    limit_.resize(count);
    for (std::size_t k = 0; k < count; ++k) {
      limit_[k] = squared_limit(max_distance + kSlack + radius_sum_[k]);
    }
    limit_key_ = max_distance;
    limit_set_ = true;
  }
  candidates_.clear();
  lower_.clear();
  for (std::size_t k = 0; k < count; ++k) {
    const double squared =
        (centres_.row(first_[k]) - centres_.row(second_[k])).squaredNorm();
    if (squared <= limit_[k]) {
      candidates_.push_back(static_cast<int>(k));
      lower_.push_back(squared);
    }
  }
  groups_.resize(candidates_.size());
  geometry_a_.resize(candidates_.size());
  other_.resize(candidates_.size());
  for (std::size_t c = 0; c < candidates_.size(); ++c) {
    const int k = candidates_[c];
    groups_[c] = group_[k];
    geometry_a_[c] = first_[k];
    other_[c] = second_[k];
  }
  if (!per_geometry && candidates_.size() > kFew) {
    upper_.resize(candidates_.size());
    for (std::size_t c = 0; c < candidates_.size(); ++c) {
      const double between = std::sqrt(lower_[c]);
      lower_[c] = between - radius_sum_[candidates_[c]];
      upper_[c] = between - inner_sum_[candidates_[c]];
    }
    below_least(group_count_);
  }
  closest_per_group(max_distance, per_geometry);
}

void CollisionScene::measure_obstacles(double max_distance, bool per_geometry) {
  const std::size_t count = geometries_.size();
  if (!obstacle_limit_set_ || max_distance != obstacle_limit_key_) {
    // inside a box is 0 from its outside (broad_phase.py): compare with 0 at least
    const double reach = std::max(max_distance, 0.0) + kSlack;
    obstacle_limit_.resize(obstacles_.size() * count);
    for (std::size_t k = 0; k < obstacles_.size(); ++k) {
      for (std::size_t g = 0; g < count; ++g) {
        obstacle_limit_[k * count + g] =
            squared_limit(reach + geometries_[g].radius + obstacles_[k].swell);
      }
    }
    obstacle_limit_key_ = max_distance;
    obstacle_limit_set_ = true;
  }
  candidates_.clear();
  groups_.clear();
  geometry_a_.clear();
  other_.clear();
  lower_.clear();
  upper_.clear();
  const bool refine = !per_geometry;
  for (std::size_t k = 0; k < obstacles_.size(); ++k) {
    const SceneObstacle& obstacle = obstacles_[k];
    for (std::size_t g = 0; g < count; ++g) {
      const Eigen::Vector3d local =
          (obstacle.rotation * centres_.row(static_cast<Eigen::Index>(g)).transpose() -
           obstacle.offset)
              .cwiseAbs();
      const double outside2 = (local - obstacle.outer).cwiseMax(0.0).squaredNorm();
      if (!(outside2 <= obstacle_limit_[k * count + g])) continue;
      const RobotGeometry& geometry = geometries_[g];
      candidates_.push_back(static_cast<int>(g));
      groups_.push_back(static_cast<int>(k) * link_count_ + geometry.link);
      geometry_a_.push_back(static_cast<int>(g));
      other_.push_back(-1 - static_cast<int>(k));
      if (refine) {  // bounds on s(c, O): below outside the outer box, above the inner
        const double outside = std::sqrt(outside2);
        const double below = outside > 0.0 ? outside - obstacle.swell
                                            : -std::numeric_limits<double>::infinity();
        const double above =
            std::sqrt((local - obstacle.inner).cwiseMax(0.0).squaredNorm()) - obstacle.swell;
        lower_.push_back(below - geometry.radius);
        upper_.push_back(above - geometry.inner);
      }
    }
  }
  if (refine && candidates_.size() > kFew) {
    below_least(static_cast<int>(obstacles_.size()) * link_count_);
  }
  closest_per_group(max_distance, per_geometry);
}

void CollisionScene::below_least(int group_count) {
  least_.assign(static_cast<std::size_t>(group_count), std::numeric_limits<double>::infinity());
  for (std::size_t c = 0; c < groups_.size(); ++c) {
    double& least = least_[static_cast<std::size_t>(groups_[c])];
    least = std::min(least, upper_[c]);
  }
  std::size_t kept = 0;
  for (std::size_t c = 0; c < groups_.size(); ++c) {
    if (lower_[c] <= least_[static_cast<std::size_t>(groups_[c])] + kSlack) {
      groups_[kept] = groups_[c];
      geometry_a_[kept] = geometry_a_[c];
      other_[kept] = other_[c];
      ++kept;
    }
  }
  groups_.resize(kept);
  geometry_a_.resize(kept);
  other_.resize(kept);
}

void CollisionScene::closest_per_group(double max_distance, bool per_geometry) {
  bool have = false;
  int best_group = 0;
  Found best{}, found{};
  for (std::size_t c = 0; c < groups_.size(); ++c) {
    if (have && groups_[c] != best_group) {
      found_.push_back(best);
      have = false;
    }
    const int g = geometry_a_[c], other = other_[c];
    const RobotGeometry& geometry = geometries_[static_cast<std::size_t>(g)];
    double distance;
    if (other >= 0) {
      distance = coal_distance(*geometry.shape, placements_[static_cast<std::size_t>(g)],
                               *geometries_[static_cast<std::size_t>(other)].shape,
                               placements_[static_cast<std::size_t>(other)], found);
    } else {
      const SceneObstacle& obstacle = obstacles_[static_cast<std::size_t>(-1 - other)];
      distance = coal_distance(*geometry.shape, placements_[static_cast<std::size_t>(g)],
                               *obstacle.shape, obstacle.placement, found);
    }
    if (distance > max_distance) continue;
    found.geometry_a = g;
    found.other = other;
    if (per_geometry) {
      found_.push_back(found);
    } else if (!have || distance < best.distance) {
      best = found;
      best_group = groups_[c];
      have = true;
    }
  }
  if (have) found_.push_back(best);
}

double CollisionScene::coal_distance(const coal::CollisionGeometry& a, const pinocchio::SE3& pa,
                                     const coal::CollisionGeometry& b, const pinocchio::SE3& pb,
                                     Found& found) {
  result_.clear();
  const double distance =
      coal::distance(&a, coal::Transform3s(pa.rotation(), pa.translation()), &b,
                     coal::Transform3s(pb.rotation(), pb.translation()), request_, result_);
  found.distance = result_.min_distance;
  found.point_a = result_.nearest_points[0];
  found.point_b = result_.nearest_points[1];
  found.normal = result_.normal;
  return distance;
}

}  // namespace qpik
