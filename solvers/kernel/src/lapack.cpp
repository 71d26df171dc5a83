#include "lapack.hpp"

#include <algorithm>

namespace qpik {

namespace {
Dgesvd* dgesvd = nullptr;
}  // namespace

void set_dgesvd(Dgesvd* routine) { dgesvd = routine; }

bool SingularValues::compute(Eigen::MatrixXd& A, int rows, int cols, Eigen::VectorXd& values,
                             Eigen::MatrixXd* Vt, Eigen::MatrixXd* U) {
  if (dgesvd == nullptr || rows <= 0 || cols <= 0) return false;
  char jobu = U == nullptr ? 'N' : 'S', jobvt = Vt == nullptr ? 'N' : 'A';
  int m = rows, n = cols, lda = static_cast<int>(A.rows()), one = 1, info = 0;
  double unused = 0.0;
  double* vt = &unused;
  double* u = &unused;
  int ldvt = 1, ldu = 1;
  if (Vt != nullptr) {
    Vt->resize(cols, cols);
    vt = Vt->data();
    ldvt = cols;
  }
  if (U != nullptr) {
    U->resize(rows, std::min(rows, cols));
    u = U->data();
    ldu = rows;
  }
  int query = -1;
  double size = 0.0;
  dgesvd(&jobu, &jobvt, &m, &n, A.data(), &lda, &unused, u, &ldu, vt, &ldvt, &size, &query,
         &info);
  if (info != 0) return false;
  if (work_.size() < static_cast<Eigen::Index>(size)) work_.resize(static_cast<Eigen::Index>(size));
  values.resize(std::min(rows, cols));
  int lwork = static_cast<int>(work_.size());
  dgesvd(&jobu, &jobvt, &m, &n, A.data(), &lda, values.data(), u, &ldu, vt, &ldvt,
         work_.data(), &lwork, &info);
  return info == 0;
}

}  // namespace qpik
