// Singular values through LAPACK's dgesvd, the routine numpy and SciPy call:
// SciPy exports it to compiled code (scipy.linalg.cython_lapack), and the
// module takes its address at import (qpik/solvers/kernel/__init__.py), so the
// kernel links no LAPACK of its own and its values are qpik/solvers/linalg.py's.
// Eigen's JacobiSVD takes about 10 us on a 13x7 matrix, dgesvd about 3.
#pragma once

#include <Eigen/Core>

namespace qpik {

using Dgesvd = void(char* jobu, char* jobvt, int* m, int* n, double* a, int* lda, double* s,
                    double* u, int* ldu, double* vt, int* ldvt, double* work, int* lwork,
                    int* info);

// Sets the routine (once, at import).
void set_dgesvd(Dgesvd* routine);

class SingularValues {
 public:
  SingularValues(int max_rows, int cols);

  // The min(rows, cols) singular values of the top `rows` rows of A (column major,
  // max_rows x cols, overwritten), descending. False without the routine, when it
  // fails, or for rows == 0.
  bool compute(Eigen::MatrixXd& A, int rows, Eigen::VectorXd& values);

 private:
  int max_rows_, cols_;
  Eigen::VectorXd work_;  // sized on the first call, for the largest problem
};

}  // namespace qpik
