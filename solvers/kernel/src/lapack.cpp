#include "lapack.hpp"

#include <algorithm>

namespace qpik {

namespace {
Dgesvd* dgesvd = nullptr;
}  // namespace

void set_dgesvd(Dgesvd* routine) { dgesvd = routine; }

SingularValues::SingularValues(int max_rows, int cols) : max_rows_(max_rows), cols_(cols) {}

bool SingularValues::compute(Eigen::MatrixXd& A, int rows, Eigen::VectorXd& values) {
  if (dgesvd == nullptr || rows <= 0 || cols_ <= 0) return false;
  char none = 'N';
  int m = rows, n = cols_, lda = max_rows_, one = 1, info = 0;
  double unused = 0.0;
  if (work_.size() == 0) {  // the workspace query, for the largest problem
    int query = -1, largest = max_rows_;
    double size = 0.0;
    dgesvd(&none, &none, &largest, &n, A.data(), &lda, &unused, &unused, &one, &unused, &one,
           &size, &query, &info);
    if (info != 0) return false;
    const int k = std::min(max_rows_, cols_);
    work_.resize(std::max({static_cast<int>(size), 3 * k + std::max(max_rows_, cols_), 5 * k}));
  }
  values.resize(std::min(rows, cols_));
  int lwork = static_cast<int>(work_.size());
  dgesvd(&none, &none, &m, &n, A.data(), &lda, values.data(), &unused, &one, &unused, &one,
         work_.data(), &lwork, &info);
  return info == 0;
}

}  // namespace qpik
