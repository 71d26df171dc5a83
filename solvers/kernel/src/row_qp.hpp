// The QP of a strict cascade's lower level (qpik/solvers/priorities.py):
//   min 1/2 x^T H x + c^T x   s.t.   G x <= h,   H positive definite, h >= 0,
// so that x = 0 (the higher levels' answer) is feasible.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/QR>
#include <Eigen/Core>
#include <vector>

namespace qpik {

// A primal active-set method on the rows (Nocedal & Wright, Numerical
// Optimization, 2nd ed., Algorithm 16.3), started at the feasible x = 0. Each
// iteration solves for the minimiser on the working set's faces exactly, in the
// null-space form (Section 16.2): with G_W^T = [Y N] [R; 0], the faces are
// x = Y R^-T h_W + N y, and y minimises the reduced objective. The working rows
// then hold to rounding however badly H is conditioned (the range-space form,
// through H^-1, left them 1e-6 off at cond(H) = 1e10). The answer is the
// problem's unique minimiser to rounding, as DAQP's is, computed from the final
// working set alone.
//
// Its buffers grow to the largest problem seen: a solve allocates only when the
// sizes grow.
class RowQP {
 public:
  // Writes the minimiser to x (r) and returns the iterations taken, or a
  // negative value: -1 when H is not positive definite, -2 when the iteration
  // cap was reached, -3 when the working rows are linearly dependent. `scale`: the
  // size of the problem's gradients that a multiplier's sign is judged against
  // (0: max(1, |c|)). `warm`: try the working rows of the last warm solve first, kept
  // when the minimiser on their faces meets every row with multipliers >= 0 (the
  // problem's KKT conditions, so its unique minimiser), else start cold.
  int solve(const Eigen::Ref<const Eigen::MatrixXd>& H, const Eigen::Ref<const Eigen::VectorXd>& c,
            const Eigen::Ref<const Eigen::MatrixXd>& G, const Eigen::Ref<const Eigen::VectorXd>& h,
            Eigen::Ref<Eigen::VectorXd> x, double scale = 0.0, bool warm = false);

  // Forgets the last working rows.
  void reset() {
    guess_.clear();
    guess_keys_.clear();
  }

  // The same with bounds, lower <= x <= upper, from the start x0 = 0 clipped into
  // them: the rows in y = x - x0 with every finite bound as one more row. Where x0
  // breaks a row the problem is solved in elastic form (below). Returns -4 when no
  // point meets every row and bound (the caller solves otherwise). `keys`: one per row
  // of G, what the row stands for (a pair, a face), so that the last answer's working
  // rows are found again when rows come and go between solves (none: the row's index).
  int solve(const Eigen::Ref<const Eigen::MatrixXd>& H, const Eigen::Ref<const Eigen::VectorXd>& c,
            const Eigen::Ref<const Eigen::VectorXd>& lower,
            const Eigen::Ref<const Eigen::VectorXd>& upper,
            const Eigen::Ref<const Eigen::MatrixXd>& G, const Eigen::Ref<const Eigen::VectorXd>& h,
            Eigen::Ref<Eigen::VectorXd> x, const std::vector<long long>* keys = nullptr);

 private:
  Eigen::HouseholderQR<Eigen::MatrixXd> qr_;  // of G_W^T
  Eigen::LLT<Eigen::MatrixXd> reduced_;       // of N^T H N
  Eigen::MatrixXd rows_, Q_, NHN_;
  Eigen::VectorXd particular_, gradient_, multipliers_, target_, step_, y_;
  // Where x0 breaks rows: first a point that meets them all (phase 1, in elastic form:
  // one more variable s >= 0 relaxing each broken row, minimised from s = the largest
  // breach), then the problem from there. Moves start_ to that point and writes the
  // answer from it to shifted_x_; returns the iterations, -4 when no point meets every
  // row and bound.
  int elastic(const Eigen::Ref<const Eigen::MatrixXd>& H, int m, double scale);

  // The minimiser on the faces of the working rows (target_) and their multipliers;
  // -1 when H is not positive definite on them, -3 when they are dependent.
  int faces(const Eigen::Ref<const Eigen::MatrixXd>& H, const Eigen::Ref<const Eigen::VectorXd>& c,
            const Eigen::Ref<const Eigen::MatrixXd>& G, const Eigen::Ref<const Eigen::VectorXd>& h);
  // Whether guess_'s rows hold the minimiser (working_ set to them).
  bool guessed(const Eigen::Ref<const Eigen::MatrixXd>& H, const Eigen::Ref<const Eigen::VectorXd>& c,
               const Eigen::Ref<const Eigen::MatrixXd>& G, const Eigen::Ref<const Eigen::VectorXd>& h,
               double tolerance);
  std::vector<int> guess_;  // the last warm solve's working rows
  // The bounded solve's rows by what they stand for: G's keys, then -1 - (2 joint + side)
  // for a bound; its last working rows by key.
  std::vector<long long> row_keys_, guess_keys_;

  Eigen::MatrixXd shifted_G_;  // for the bounded solve
  Eigen::VectorXd start_, shifted_c_, shifted_h_, shifted_x_;
  Eigen::MatrixXd elastic_H_, elastic_G_;
  Eigen::VectorXd elastic_c_, elastic_h_, elastic_x_;
  std::vector<int> working_;
  std::vector<char> in_working_;
};

}  // namespace qpik
