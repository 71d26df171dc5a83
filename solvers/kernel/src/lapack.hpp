// The singular value decomposition through LAPACK's dgesvd, the routine numpy and
// SciPy call: SciPy exports it to compiled code (scipy.linalg.cython_lapack), and
// the module takes its address at import (qpik/solvers/kernel/__init__.py), so the
// kernel links no LAPACK of its own and decomposes as qpik/solvers/linalg.py does.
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
  // The min(rows, cols) singular values of the top `rows` rows and first `cols`
  // columns of A (column major, overwritten), descending; with Vt, also the complete
  // V^T (cols x cols); with U, also the thin U (rows x min(rows, cols)). False without
  // the routine, when it fails, or for an empty matrix.
  bool compute(Eigen::MatrixXd& A, int rows, int cols, Eigen::VectorXd& values,
               Eigen::MatrixXd* Vt = nullptr, Eigen::MatrixXd* U = nullptr);

 private:
  Eigen::VectorXd work_;  // grows to the largest problem's optimal size
};

}  // namespace qpik
