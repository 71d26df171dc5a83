// The box-constrained QP of a step and of an IK iteration:
//   min 1/2 x^T H x + c^T x   s.t.   lower <= x <= upper,   H positive definite.
#pragma once

#include <Eigen/Core>
#include <vector>

namespace qpik {

// A primal active-set method on the bounds (Nocedal & Wright, Numerical
// Optimization, 2nd ed., Algorithm 16.3 with bound constraints): each iteration
// solves the free variables' Newton system exactly, so the answer is the
// problem's unique minimiser to rounding, as DAQP's is. The working set is kept
// between solves: a control loop's next problem usually has the same active
// bounds, and then one Newton system answers it.
//
// Every buffer is sized once, for n variables: a solve allocates nothing.
class BoxQP {
 public:
  explicit BoxQP(int n);

  // Writes the minimiser to x and returns the iterations taken, or a negative
  // value: -1 when H is not positive definite on the free variables, -2 when
  // the iteration cap was reached (then x is feasible but not optimal).
  int solve(const Eigen::Ref<const Eigen::MatrixXd>& H, const Eigen::Ref<const Eigen::VectorXd>& c,
            const Eigen::Ref<const Eigen::VectorXd>& lower,
            const Eigen::Ref<const Eigen::VectorXd>& upper, Eigen::Ref<Eigen::VectorXd> x);

  // Forget the working set (the next solve starts with every variable free).
  void reset();

  int size() const { return n_; }

 private:
  // Cholesky factor of H restricted to free_ (k x k, lower triangle of factor_);
  // false when a pivot is not positive.
  bool factor(const Eigen::Ref<const Eigen::MatrixXd>& H, int k);
  // Solves (L L^T) p = rhs in place, on the first k entries.
  void substitute(int k, Eigen::VectorXd& rhs) const;

  int n_;
  std::vector<int> state_;  // -1: held at its lower bound, +1: at its upper, 0: free
  std::vector<int> free_;
  Eigen::MatrixXd factor_;
  Eigen::VectorXd gradient_, step_;
};

}  // namespace qpik
