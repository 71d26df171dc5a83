#include "row_qp.hpp"

#include <algorithm>
#include <cmath>

namespace qpik {

namespace {
// A multiplier of the wrong sign by less than this (relative to the problem's scale)
// is rounding, not a reason to leave its face (as in BoxQP).
constexpr double kMultiplierTolerance = 1e-13;
// A row that the faces' minimiser oversteps by less than this (relative to its side)
// does not block it: the answer stands on that row to rounding either way.
constexpr double kFeasibilityTolerance = 1e-13;
// A working row whose QR pivot falls below this (relative to the largest) depends on
// the others.
constexpr double kDependentRows = 1e-12;
// A row that the step runs along to rounding (its rate below this, relative to the row's
// and the step's lengths) does not block it: a row in the working rows' span, such as
// the second of two equal bounds, whose rate is 0 but for rounding. Crossing it costs at
// most this relative amount, which the feasibility tolerance covers.
constexpr double kParallelRate = 1e-12;
}  // namespace

int RowQP::faces(const Eigen::Ref<const Eigen::MatrixXd>& H,
                 const Eigen::Ref<const Eigen::VectorXd>& c,
                 const Eigen::Ref<const Eigen::MatrixXd>& G,
                 const Eigen::Ref<const Eigen::VectorXd>& h) {
  // The minimiser on the working rows' faces: x = Y R^-T h_W + N y with
  // (N^T H N) y = -N^T (c + H Y R^-T h_W), and its multipliers
  // lambda = -R^-1 Y^T (H x + c) (so that H x + c + G_W^T lambda = 0).
  const int r = static_cast<int>(H.rows());
  const int k = static_cast<int>(working_.size());
  if (k > r) return -3;
  if (k >= 1) {
    rows_.resize(r, k);
    for (int a = 0; a < k; ++a) rows_.col(a) = G.row(working_[a]).transpose();
    qr_.compute(rows_);
    Q_ = qr_.householderQ();
    const auto R = qr_.matrixQR().topLeftCorner(k, k).triangularView<Eigen::Upper>();
    const double largest = qr_.matrixQR().diagonal().head(k).cwiseAbs().maxCoeff();
    for (int a = 0; a < k; ++a) {
      if (!(std::abs(qr_.matrixQR()(a, a)) > kDependentRows * largest)) return -3;
    }
    multipliers_.resize(k);
    for (int a = 0; a < k; ++a) multipliers_[a] = h[working_[a]];
    R.transpose().solveInPlace(multipliers_);  // R^-T h_W
    particular_.noalias() = Q_.leftCols(k) * multipliers_;
  } else {
    Q_.setIdentity(r, r);
    particular_.setZero(r);
  }
  const int free = r - k;
  target_ = particular_;
  if (free > 0) {
    const auto N = Q_.rightCols(free);
    NHN_.noalias() = N.transpose() * H * N;
    reduced_.compute(NHN_);
    if (reduced_.info() != Eigen::Success) return -1;
    gradient_.noalias() = H * particular_;
    gradient_ += c;
    y_.noalias() = -(N.transpose() * gradient_);
    reduced_.solveInPlace(y_);
    target_.noalias() += N * y_;
  }
  if (k >= 1) {
    gradient_.noalias() = H * target_;
    gradient_ += c;
    multipliers_.noalias() = -(Q_.leftCols(k).transpose() * gradient_);
    qr_.matrixQR().topLeftCorner(k, k).triangularView<Eigen::Upper>().solveInPlace(multipliers_);
  }
  return 0;
}

bool RowQP::guessed(const Eigen::Ref<const Eigen::MatrixXd>& H,
                    const Eigen::Ref<const Eigen::VectorXd>& c,
                    const Eigen::Ref<const Eigen::MatrixXd>& G,
                    const Eigen::Ref<const Eigen::VectorXd>& h, double tolerance) {
  const int m = static_cast<int>(G.rows());
  working_.clear();
  in_working_.assign(m, 0);
  for (int i : guess_) {
    if (i < 0 || i >= m || in_working_[i]) return false;
    working_.push_back(i);
    in_working_[i] = 1;
  }
  if (faces(H, c, G, h) != 0) return false;
  for (Eigen::Index a = 0; a < multipliers_.size(); ++a) {
    if (multipliers_[a] < -tolerance) return false;
  }
  for (int i = 0; i < m; ++i) {
    if (in_working_[i]) continue;
    if (G.row(i).dot(target_) - h[i] > kFeasibilityTolerance * (1.0 + std::abs(h[i]))) {
      return false;
    }
  }
  return true;
}

int RowQP::solve(const Eigen::Ref<const Eigen::MatrixXd>& H,
                 const Eigen::Ref<const Eigen::VectorXd>& c,
                 const Eigen::Ref<const Eigen::MatrixXd>& G,
                 const Eigen::Ref<const Eigen::VectorXd>& h, Eigen::Ref<Eigen::VectorXd> x,
                 double scale, bool warm) {
  const int r = static_cast<int>(H.rows());
  const int m = static_cast<int>(G.rows());
  working_.clear();
  in_working_.assign(m, 0);
  const double tolerance =
      kMultiplierTolerance * (scale > 0.0 ? scale : std::max(1.0, c.cwiseAbs().maxCoeff()));
  // The last answer's working rows, where they are this problem's too: its KKT conditions
  // checked, the minimiser in one solve on the faces instead of one per row entering.
  if (warm && !guess_.empty()) {
    if (guessed(H, c, G, h, tolerance)) {
      x = target_;
      return 1;
    }
    working_.clear();
    in_working_.assign(m, 0);
  }
  x.setZero();
  const int max_iterations = 4 * (m + r) + 10;
  for (int iteration = 1; iteration <= max_iterations; ++iteration) {
    const int k = static_cast<int>(working_.size());
    const int code = faces(H, c, G, h);
    if (code != 0) return code;
    // Ratio test: the first row outside the working set that the way to it crosses.
    step_ = target_ - x;
    const double length = step_.norm();
    double alpha = 1.0;
    int blocking = -1;
    for (int i = 0; i < m; ++i) {
      if (in_working_[i]) continue;
      if (G.row(i).dot(target_) - h[i] <= kFeasibilityTolerance * (1.0 + std::abs(h[i]))) continue;
      const double rate = G.row(i).dot(step_);
      if (!(rate > kParallelRate * G.row(i).norm() * length)) continue;
      const double t = std::max(0.0, h[i] - G.row(i).dot(x)) / rate;
      if (t < alpha) alpha = t, blocking = i;
    }
    if (blocking >= 0) {
      x += alpha * step_;
      working_.push_back(blocking);
      in_working_[blocking] = 1;
      continue;
    }
    x = target_;
    // On the faces' minimiser: leave the row whose multiplier is the most negative, or stop.
    int release = -1;
    double worst = -tolerance;
    for (int a = 0; a < k; ++a) {
      if (multipliers_[a] < worst) worst = multipliers_[a], release = a;
    }
    if (release < 0) {
      if (warm) guess_ = working_;
      return iteration;
    }
    in_working_[working_[release]] = 0;
    working_.erase(working_.begin() + release);
  }
  return -2;
}

int RowQP::solve(const Eigen::Ref<const Eigen::MatrixXd>& H,
                 const Eigen::Ref<const Eigen::VectorXd>& c,
                 const Eigen::Ref<const Eigen::VectorXd>& lower,
                 const Eigen::Ref<const Eigen::VectorXd>& upper,
                 const Eigen::Ref<const Eigen::MatrixXd>& G,
                 const Eigen::Ref<const Eigen::VectorXd>& h, Eigen::Ref<Eigen::VectorXd> x,
                 const std::vector<long long>* keys) {
  const int n = static_cast<int>(H.rows());
  const int m = static_cast<int>(G.rows());
  start_.resize(n);
  int bounds = 0;
  for (int i = 0; i < n; ++i) {
    start_[i] = std::min(std::max(0.0, lower[i]), upper[i]);
    bounds += (std::isfinite(upper[i]) ? 1 : 0) + (std::isfinite(lower[i]) ? 1 : 0);
  }
  shifted_G_.setZero(m + bounds, n);
  shifted_h_.resize(m + bounds);
  shifted_G_.topRows(m) = G;
  shifted_h_.head(m).noalias() = h - G * start_;
  bool broken = false;
  for (int i = 0; i < m; ++i) broken = broken || shifted_h_[i] < 0.0;
  row_keys_.resize(static_cast<std::size_t>(m + bounds));
  for (int i = 0; i < m; ++i) {
    row_keys_[static_cast<std::size_t>(i)] =
        keys != nullptr && static_cast<int>(keys->size()) == m ? (*keys)[i] : i;
  }
  int row = m;
  for (int i = 0; i < n; ++i) {
    if (std::isfinite(upper[i])) {
      shifted_G_(row, i) = 1.0;
      row_keys_[static_cast<std::size_t>(row)] = -1 - 2LL * i;
      shifted_h_[row++] = upper[i] - start_[i];
    }
    if (std::isfinite(lower[i])) {
      shifted_G_(row, i) = -1.0;
      row_keys_[static_cast<std::size_t>(row)] = -2 - 2LL * i;
      shifted_h_[row++] = start_[i] - lower[i];
    }
  }
  // The last working rows, found again by what they stand for.
  guess_.clear();
  for (long long key : guess_keys_) {
    const auto found = std::find(row_keys_.begin(), row_keys_.end(), key);
    if (found != row_keys_.end()) guess_.push_back(static_cast<int>(found - row_keys_.begin()));
  }
  shifted_c_ = c;
  shifted_c_.noalias() += H * start_;
  shifted_x_.resize(n);
  const double scale = std::max(1.0, shifted_c_.cwiseAbs().maxCoeff());
  int iterations = 0;
  if (!broken) {
    iterations = solve(H, shifted_c_, shifted_G_, shifted_h_, shifted_x_, scale, true);
  } else if (!guess_.empty() && guessed(H, shifted_c_, shifted_G_, shifted_h_,
                                         kMultiplierTolerance * scale)) {
    // The last working rows checked from here: a point that meets every row is not
    // needed to check a minimiser, only to search for one.
    shifted_x_ = target_;
    iterations = 1;
  } else {
    iterations = elastic(H, m, scale);
  }
  if (iterations < 0) return iterations;
  guess_keys_.clear();
  for (int i : working_) guess_keys_.push_back(row_keys_[static_cast<std::size_t>(i)]);
  // On a bound to the bit, as the bound's row holds y to rounding.
  x = (start_ + shifted_x_).cwiseMax(lower).cwiseMin(upper);
  return iterations;
}

int RowQP::elastic(const Eigen::Ref<const Eigen::MatrixXd>& H, int m, double scale) {
  const int n = static_cast<int>(H.rows());
  const int rows = static_cast<int>(shifted_G_.rows());
  // Phase 1: a point that meets every row, y1 = argmin s + s^2 / 2 + delta |y|^2 / 2
  // with G_i y - s <= h_i on the broken rows, s = breach + sigma from sigma = 0 (feasible).
  // The penalty 1 exceeds the rows' multipliers, about delta |y| / |G_i|, so s ends at 0
  // on its bound wherever a point exists; a smaller delta is tried before concluding none.
  double breach = 0.0;
  for (int i = 0; i < m; ++i) breach = std::max(breach, -shifted_h_[i]);
  elastic_G_.setZero(rows + 1, n + 1);
  elastic_G_.topLeftCorner(rows, n) = shifted_G_;
  elastic_h_.resize(rows + 1);
  elastic_h_.head(rows) = shifted_h_;
  for (int i = 0; i < m; ++i) {
    if (shifted_h_[i] < 0.0) {
      elastic_G_(i, n) = -1.0;
      elastic_h_[i] += breach;
    }
  }
  elastic_G_(rows, n) = -1.0;  // s >= 0
  elastic_h_[rows] = breach;
  elastic_c_.setZero(n + 1);
  elastic_c_[n] = 1.0 + breach;
  elastic_x_.resize(n + 1);
  bool found = false;
  for (double delta = 1e-6; delta >= 1e-12 && !found; delta *= 1e-3) {
    elastic_H_ = delta * Eigen::MatrixXd::Identity(n + 1, n + 1);
    elastic_H_(n, n) = 1.0;
    const int iterations = solve(elastic_H_, elastic_c_, elastic_G_, elastic_h_, elastic_x_, 1.0);
    if (iterations < 0) return iterations;
    found = in_working_[rows] != 0;  // on s = 0
  }
  if (!found) return -4;
  // Phase 2: the problem itself from y1, its rows shifted there (met to rounding).
  start_ += elastic_x_.head(n);
  shifted_h_.noalias() -= shifted_G_ * elastic_x_.head(n);
  shifted_h_ = shifted_h_.cwiseMax(0.0);
  shifted_c_.noalias() += H * elastic_x_.head(n);
  return solve(H, shifted_c_, shifted_G_, shifted_h_, shifted_x_, scale, true);
}

}  // namespace qpik
