// A robot's collision geometry and obstacles as coal shapes, and the distance query of
// qpik/robots/urdf_collision.py (PinocchioCollision.distances) on them: the same
// bounding-ball broad phase (robots/broad_phase.py), the same coal calls, each link
// pair's closest geometry pair (robots/closest_pairs.py) or every pair within reach.
#pragma once

#include <coal/collision_object.h>
#include <coal/distance.h>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include <Eigen/Core>
#include <memory>
#include <vector>

#include "arm.hpp"

namespace qpik {

using Points3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

// Pairs at one configuration, in the base frame: what the collision limit's damper rows
// are made of (collision_limit.py damper_rows) and what names each pair in Python.
struct CollisionPairs {
  std::vector<int> frame_a, frame_b;  // the links' frames; frame_b -1 for an obstacle
  std::vector<int> geometry_a, other;  // a's geometry; b's geometry, or -1 - obstacle index
  Points3 point_a, point_b, normal;
  Eigen::VectorXd distance;
  double gain = 1.0, minimum_distance = 0.0, recovery_speed = 0.0;
  double still = 0.0;  // a row this short constrains nothing and is left out
};

// One robot geometry: its shape, the joint that moves it and its placement there, its
// link (numbered as GeometryBounds.link_of, and by frame id) and its balls.
struct RobotGeometry {
  std::shared_ptr<coal::CollisionGeometry> shape;
  int joint = 0;
  pinocchio::SE3 placement;
  int link = 0, frame = 0;
  Eigen::Vector3d centre;  // the balls' centre in the joint's frame [m]
  double radius = 0.0, inner = 0.0;
};

// One obstacle: its shape and pose in Pinocchio's world, and its bounding boxes there
// (ObstacleBounds: local = |rotation c - offset|, a box `outer` / `inner` swelled by `swell`).
struct SceneObstacle {
  std::shared_ptr<coal::CollisionGeometry> shape;
  pinocchio::SE3 placement;
  Eigen::Matrix3d rotation;
  Eigen::Vector3d offset, outer, inner;
  double swell = 0.0;
  int key = 0;  // the first obstacle with this one's label: pairs of one label share a floor
};

class CollisionScene {
 public:
  // pairs: the self-collision geometry pairs (first, second), group by group; group:
  // each pair's link pair. transform_base_world: the base frame's pose inverse, applied
  // to the results unless base_is_world.
  CollisionScene(const Arm& arm, std::vector<RobotGeometry> geometries, std::vector<int> first,
                 std::vector<int> second, std::vector<int> group, int link_count,
                 bool base_is_world, const Eigen::Matrix4d& transform_base_world);

  void set_obstacles(std::vector<SceneObstacle> obstacles);
  int dof() const { return model_.nv; }

  // The pairs within max_distance [m] at q, links first (self_collision), then each
  // obstacle against the links: every geometry pair (per_geometry) or each group's
  // closest (the first of equals). Writes out's pairs; its settings are left alone.
  void measure(const Eigen::Ref<const Eigen::VectorXd>& q, double max_distance,
               bool per_geometry, bool self_collision, CollisionPairs& out);

  // The key of a pair's second side: a link's frame, or -1 - its obstacle's key.
  int side_key(const CollisionPairs& pairs, int i) const;

 private:
  // A measured pair, in Pinocchio's world.
  struct Found {
    int geometry_a, other;
    double distance;
    Eigen::Vector3d point_a, point_b, normal;
  };
  void measure_self(double max_distance, bool per_geometry);
  void measure_obstacles(double max_distance, bool per_geometry);
  // Leaves out the candidates whose lower bound is past their group's least upper bound
  // (broad_phase._below_least); lower_, upper_, groups_ are per candidate.
  void below_least(int group_count);
  // Measures the candidates (groups_ their groups, in order) and keeps what
  // closest_per_group yields; item k is geometry_a_[k] against other_[k].
  void closest_per_group(double max_distance, bool per_geometry);
  // coal's distance between two placed shapes [m], writing its points and normal.
  double coal_distance(const coal::CollisionGeometry& a, const pinocchio::SE3& pa,
                       const coal::CollisionGeometry& b, const pinocchio::SE3& pb, Found& found);

  const pinocchio::Model& model_;
  pinocchio::Data data_;
  std::vector<RobotGeometry> geometries_;
  std::vector<int> first_, second_, group_;
  int group_count_ = 0, link_count_ = 0;
  std::vector<double> radius_sum_, inner_sum_;
  double limit_key_ = -1.0, obstacle_limit_key_ = -1.0;
  bool limit_set_ = false, obstacle_limit_set_ = false;
  std::vector<double> limit_, obstacle_limit_;  // squared reach per pair, per (obstacle, geometry)
  bool base_is_world_;
  pinocchio::SE3 base_world_;
  std::vector<SceneObstacle> obstacles_;
  // per call: the geometries' placements and centres in the world
  std::vector<pinocchio::SE3> placements_;
  Points3 centres_;
  std::vector<Found> found_;
  std::vector<int> candidates_, groups_, geometry_a_, other_;
  std::vector<double> lower_, upper_, least_;
  coal::DistanceRequest request_;
  coal::DistanceResult result_;
};

}  // namespace qpik
