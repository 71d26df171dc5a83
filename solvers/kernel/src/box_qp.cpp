#include "box_qp.hpp"

#include <algorithm>
#include <cmath>

namespace qpik {

namespace {
// A multiplier of the wrong sign by less than this (relative to the problem's
// scale) is rounding, not a reason to free its variable: releasing on noise can
// cycle between two working sets.
constexpr double kMultiplierTolerance = 1e-13;
}  // namespace

BoxQP::BoxQP(int n)
    : n_(n), state_(n, 0), free_(n, 0), factor_(n, n), gradient_(n), step_(n) {}

void BoxQP::reset() { std::fill(state_.begin(), state_.end(), 0); }

bool BoxQP::factor(const Eigen::Ref<const Eigen::MatrixXd>& H, int k) {
  for (int a = 0; a < k; ++a) {
    const int i = free_[a];
    for (int b = 0; b <= a; ++b) {
      double sum = H(i, free_[b]);
      for (int m = 0; m < b; ++m) sum -= factor_(a, m) * factor_(b, m);
      if (a == b) {
        if (!(sum > 0.0)) return false;
        factor_(a, a) = std::sqrt(sum);
      } else {
        factor_(a, b) = sum / factor_(b, b);
      }
    }
  }
  return true;
}

void BoxQP::substitute(int k, Eigen::VectorXd& rhs) const {
  for (int a = 0; a < k; ++a) {
    double sum = rhs[a];
    for (int m = 0; m < a; ++m) sum -= factor_(a, m) * rhs[m];
    rhs[a] = sum / factor_(a, a);
  }
  for (int a = k - 1; a >= 0; --a) {
    double sum = rhs[a];
    for (int m = a + 1; m < k; ++m) sum -= factor_(m, a) * rhs[m];
    rhs[a] = sum / factor_(a, a);
  }
}

int BoxQP::solve(const Eigen::Ref<const Eigen::MatrixXd>& H,
                 const Eigen::Ref<const Eigen::VectorXd>& c,
                 const Eigen::Ref<const Eigen::VectorXd>& lower,
                 const Eigen::Ref<const Eigen::VectorXd>& upper, Eigen::Ref<Eigen::VectorXd> x) {
  const int n = n_;
  // A feasible start: the working set's variables at their bounds, the others
  // at 0 clipped into their range.
  double scale = 1.0;
  for (int i = 0; i < n; ++i) {
    if (state_[i] < 0 && !std::isfinite(lower[i])) state_[i] = 0;
    if (state_[i] > 0 && !std::isfinite(upper[i])) state_[i] = 0;
    if (state_[i] < 0) {
      x[i] = lower[i];
    } else if (state_[i] > 0) {
      x[i] = upper[i];
    } else {
      x[i] = std::min(std::max(0.0, lower[i]), upper[i]);
    }
    scale = std::max(scale, std::abs(c[i]));
  }
  const double tolerance = kMultiplierTolerance * scale;
  const int max_iterations = 4 * n + 10;
  for (int iteration = 1; iteration <= max_iterations; ++iteration) {
    int k = 0;
    for (int i = 0; i < n; ++i) {
      if (state_[i] == 0) free_[k++] = i;
    }
    // Newton step of the free variables, the others held: H_FF p = -(H x + c)_F.
    gradient_.noalias() = H * x;
    gradient_ += c;
    if (k > 0) {
      if (!factor(H, k)) return -1;
      for (int a = 0; a < k; ++a) step_[a] = -gradient_[free_[a]];
      substitute(k, step_);
    }
    // Ratio test: the first bound the step meets.
    double alpha = 1.0;
    int blocking = -1;
    int side = 0;
    for (int a = 0; a < k; ++a) {
      const int i = free_[a];
      const double p = step_[a];
      if (p < 0.0 && x[i] + p < lower[i]) {
        const double t = (lower[i] - x[i]) / p;
        if (t < alpha) alpha = t, blocking = i, side = -1;
      } else if (p > 0.0 && x[i] + p > upper[i]) {
        const double t = (upper[i] - x[i]) / p;
        if (t < alpha) alpha = t, blocking = i, side = 1;
      }
    }
    for (int a = 0; a < k; ++a) x[free_[a]] += alpha * step_[a];
    if (blocking >= 0) {
      x[blocking] = side < 0 ? lower[blocking] : upper[blocking];
      state_[blocking] = side;
      continue;
    }
    // The minimiser on this face: free the held variable whose multiplier has
    // the wrong sign by the most, or stop when none has.
    gradient_.noalias() = H * x;
    gradient_ += c;
    int release = -1;
    double worst = tolerance;
    for (int i = 0; i < n; ++i) {
      if (state_[i] == 0 || !(lower[i] < upper[i])) continue;
      const double wrong = state_[i] < 0 ? -gradient_[i] : gradient_[i];
      if (wrong > worst) worst = wrong, release = i;
    }
    if (release < 0) {
      // The answer from the final working set alone, x_F = -H_FF^-1 (c_F + H_FW x_W),
      // rather than the sum of the steps that led there: the same bits however the
      // solve was started (warm or cold), as an exact solver's answer should be.
      for (int a = 0; a < k; ++a) {
        const int i = free_[a];
        double sum = c[i];
        for (int j = 0; j < n; ++j) {
          if (state_[j] != 0) sum += H(i, j) * x[j];
        }
        step_[a] = -sum;
      }
      substitute(k, step_);
      for (int a = 0; a < k; ++a) {
        const int i = free_[a];
        x[i] = std::min(std::max(step_[a], lower[i]), upper[i]);
      }
      return iteration;
    }
    state_[release] = 0;
  }
  return -2;
}

}  // namespace qpik
