// Spectral radius (dmpc/analysis/spectral.hpp): the Arnoldi path against the dense
// Eigen::EigenSolver oracle (called here directly, not through the library) and against
// matrices of known spectrum built as sparse similarity transforms of block diagonals.
#include <dmpc/analysis/spectral.hpp>
#include <dmpc/analysis/stability.hpp>

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <iomanip>
#include <iostream>
#include <random>
#include <vector>

#include "support/sanitized.hpp"
#include "test_systems.hpp"

namespace {

using dmpc_test::kSanitized;  // smaller cases under the sanitizers

using dmpc::EigenMethod;
using dmpc::Index;
using dmpc::SpectralOptions;
using Complex = std::complex<double>;
using Sparse = dmpc::SparseMatrix<double>;
using Triplet = Eigen::Triplet<double, Index>;

// The oracle: all eigenvalues by dense QR, sorted by decreasing modulus.
std::vector<Complex> oracle(const Eigen::MatrixXd& M) {
  Eigen::EigenSolver<Eigen::MatrixXd> es(M, false);
  EXPECT_EQ(es.info(), Eigen::Success);
  std::vector<Complex> ev(es.eigenvalues().data(),
                          es.eigenvalues().data() + es.eigenvalues().size());
  std::stable_sort(ev.begin(), ev.end(),
                   [](Complex a, Complex b) { return std::abs(a) > std::abs(b); });
  return ev;
}

double oracle_radius(const Sparse& M) { return std::abs(oracle(Eigen::MatrixXd(M)).front()); }

// Each column holds about `per_column` N(0,1) entries at uniformly random rows.
Sparse random_sparse(Index n, double per_column, std::mt19937& g) {
  std::normal_distribution<double> N;
  std::uniform_real_distribution<double> U;
  std::vector<Triplet> t;
  for (Index c = 0; c < n; ++c)
    for (Index r = 0; r < n; ++r)
      if (U(g) < per_column / static_cast<double>(n)) t.emplace_back(r, c, N(g));
  Sparse M(n, n);
  M.setFromTriplets(t.begin(), t.end());
  return M;
}

Sparse block_diagonal(const std::vector<Eigen::MatrixXd>& blocks) {
  std::vector<Triplet> t;
  Index o = 0;
  for (const auto& b : blocks) {
    for (Index c = 0; c < b.cols(); ++c)
      for (Index r = 0; r < b.rows(); ++r)
        if (b(r, c) != 0) t.emplace_back(o + r, o + c, b(r, c));
    o += b.rows();
  }
  Sparse D(o, o);
  D.setFromTriplets(t.begin(), t.end());
  return D;
}

Eigen::MatrixXd rotation_block(double modulus, double angle) {
  Eigen::MatrixXd b(2, 2);
  b << modulus * std::cos(angle), -modulus * std::sin(angle), modulus * std::sin(angle),
      modulus * std::cos(angle);
  return b;
}

Eigen::MatrixXd scalar_block(double v) { return Eigen::MatrixXd::Constant(1, 1, v); }

// Block diagonal of well-conditioned random 4x4 blocks starting at `offset` (identity
// elsewhere) and its inverse, both sparse.
std::pair<Sparse, Sparse> mixing(Index n, Index offset, std::mt19937& g) {
  std::normal_distribution<double> N;
  std::vector<Triplet> s, si;
  Index i = 0;
  for (; i < offset && i < n; ++i) s.emplace_back(i, i, 1.0), si.emplace_back(i, i, 1.0);
  for (; i + 4 <= n; i += 4) {
    Eigen::Matrix4d B = Eigen::Matrix4d::Identity();
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) B(r, c) += 0.3 * N(g);
    const Eigen::Matrix4d Bi = B.inverse();
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c)
        s.emplace_back(i + r, i + c, B(r, c)), si.emplace_back(i + r, i + c, Bi(r, c));
  }
  for (; i < n; ++i) s.emplace_back(i, i, 1.0), si.emplace_back(i, i, 1.0);
  Sparse S(n, n), Si(n, n);
  S.setFromTriplets(s.begin(), s.end());
  Si.setFromTriplets(si.begin(), si.end());
  return {S, Si};
}

// S D S^-1 with S = P B2 B1 (random permutation, two overlapping block-diagonal mixings): the
// spectrum of D, in a sparse matrix that is neither normal nor block diagonal.
Sparse similar(const Sparse& D, std::mt19937& g) {
  const Index n = D.rows();
  const auto [B1, B1i] = mixing(n, 0, g);
  const auto [B2, B2i] = mixing(n, 2, g);
  Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, Index> P(n);
  P.setIdentity();
  std::shuffle(P.indices().data(), P.indices().data() + n, g);
  const Sparse inner = Sparse(B2 * B1) * D * Sparse(B1i * B2i);
  Sparse M = P * inner * P.transpose();
  M.prune(0.0);
  return M;
}

// `count` eigenvalues of modulus <= r: real ones and complex pairs, as blocks.
void add_bulk(std::vector<Eigen::MatrixXd>& blocks, Index count, double r, std::mt19937& g) {
  std::uniform_real_distribution<double> U(-1, 1);
  for (Index k = 0; k < count;) {
    if (k + 2 <= count && U(g) > 0) {
      blocks.push_back(rotation_block(r * std::abs(U(g)), 3.14159 * std::abs(U(g))));
      k += 2;
    } else {
      blocks.push_back(scalar_block(r * U(g)));
      k += 1;
    }
  }
}

void print(const char* what, const dmpc::SpectralResult<double>& r, double error) {
  std::cout << "[measure] " << what << ": n=" << r.dimension << " nnz=" << r.nonzeros
            << " method=" << dmpc::to_string(r.method) << " converged=" << r.converged
            << " iterations=" << r.iterations << " matvecs=" << r.matrix_vector_products
            << " rho=" << r.spectral_radius << " error=" << error << "\n";
}

SpectralOptions sparse_options() {
  SpectralOptions o;
  o.method = EigenMethod::Sparse;
  return o;
}

TEST(Spectral, RandomSparseMatchesTheDenseOracle) {
  std::mt19937 g(42);
  const std::pair<Index, double> cases[] = {{50, 3},  {50, 8},  {150, 3},
                                            {150, 8}, {300, 8}, {600, 3}};
  for (const auto& [n, per_column] : cases) {
    if (kSanitized && n > 150) continue;
    const Sparse M = random_sparse(n, per_column, g);
    const std::vector<Complex> ev = oracle(Eigen::MatrixXd(M));
    const double rho = std::abs(ev.front());
    const auto s = dmpc::spectral_radius(M, sparse_options());
    ASSERT_EQ(s.method, EigenMethod::Sparse);
    ASSERT_TRUE(s.converged) << s.note;
    EXPECT_LE(s.residual, 1e-10 * s.spectral_radius * (1 + 1e-6));
    EXPECT_DOUBLE_EQ(s.tolerance, 1e-10);  // met the requested tolerance, no ladder rung
    EXPECT_EQ(s.converged_eigenvalues, 6);
    EXPECT_EQ(s.dimension, n);
    EXPECT_EQ(s.nonzeros, M.nonZeros());
    EXPECT_GT(s.iterations, 0);
    EXPECT_NEAR(s.spectral_radius, rho, 1e-9 * rho) << "n=" << n;
    ASSERT_EQ(s.eigenvalues.size(), 6);
    // Every value returned is an eigenvalue, in decreasing modulus, and the first four are the
    // four of largest modulus. (Arnoldi does not promise that the last converged ones are the
    // 5th and 6th largest: at a cut through near-equal pairs it may converge the next pair.)
    for (Index k = 0; k < 6; ++k) {
      double nearest = 1e300;
      for (const Complex& e : ev) nearest = std::min(nearest, std::abs(e - s.eigenvalues(k)));
      EXPECT_LT(nearest, 1e-9 * rho) << "n=" << n << " k=" << k;
      if (k > 0) {
        EXPECT_LE(std::abs(s.eigenvalues(k)), std::abs(s.eigenvalues(k - 1)));
      }
      if (k < 4) {
        EXPECT_NEAR(std::abs(s.eigenvalues(k)), std::abs(ev[static_cast<size_t>(k)]), 1e-9 * rho)
            << "k=" << k;
      }
    }
    print("random sparse", s, std::abs(s.spectral_radius - rho) / rho);

    if (n <= 150) {
      SpectralOptions dense;
      dense.method = EigenMethod::Dense;
      const auto d = dmpc::spectral_radius(M, dense);
      EXPECT_EQ(d.method, EigenMethod::Dense);
      EXPECT_TRUE(d.converged);
      EXPECT_EQ(d.iterations, 0);
      EXPECT_EQ(d.eigenvalues.size(), n);
      EXPECT_NEAR(d.spectral_radius, rho, 1e-12 * rho);
      EXPECT_EQ(dmpc::spectral_radius(M).method, EigenMethod::Dense);  // Auto at this size
    }
  }
}

TEST(Spectral, ComplexPairOfLargestModulusJustAboveARealEigenvalue) {
  std::mt19937 g(7);
  std::vector<Eigen::MatrixXd> blocks{rotation_block(0.95, 0.3), scalar_block(0.9499999)};
  add_bulk(blocks, kSanitized ? 97 : 397, 0.8, g);
  std::shuffle(blocks.begin(), blocks.end(), g);
  const Sparse M = similar(block_diagonal(blocks), g);
  ASSERT_EQ(M.rows(), kSanitized ? 100 : 400);
  const auto s = dmpc::spectral_radius(M, sparse_options());
  ASSERT_TRUE(s.converged) << s.note;
  EXPECT_NEAR(s.spectral_radius, 0.95, 1e-9);
  // The pair first, then the real one: not the real one mistaken for the largest.
  const Complex top(0.95 * std::cos(0.3), 0.95 * std::sin(0.3));
  EXPECT_NEAR(std::abs(s.eigenvalues(0) - top) * std::abs(s.eigenvalues(0) - std::conj(top)), 0,
              1e-12);
  EXPECT_NEAR(std::abs(s.eigenvalues(0) - std::conj(s.eigenvalues(1))), 0, 1e-9);
  EXPECT_NEAR(s.eigenvalues(2).real(), 0.9499999, 1e-9);
  EXPECT_NEAR(s.eigenvalues(2).imag(), 0, 1e-9);
  const double rho = oracle_radius(M);
  EXPECT_NEAR(rho, 0.95, 1e-12);  // the construction is what it claims
  print("complex pair 0.95 vs real 0.9499999", s, std::abs(s.spectral_radius - 0.95) / 0.95);
}

TEST(Spectral, ClusterOfTenNearlyEqualModuli) {
  std::mt19937 g(11);
  std::vector<Eigen::MatrixXd> blocks;
  for (int k = 0; k < 10; ++k) blocks.push_back(scalar_block(0.97 + 1e-7 * k));  // spread 9e-7
  add_bulk(blocks, kSanitized ? 90 : 490, 0.7, g);
  std::shuffle(blocks.begin(), blocks.end(), g);
  const Sparse M = similar(block_diagonal(blocks), g);
  const double expected = 0.97 + 9e-7;
  const auto s = dmpc::spectral_radius(M, sparse_options());
  ASSERT_TRUE(s.converged) << s.note;
  EXPECT_NEAR(s.spectral_radius, expected, 1e-9 * expected);
  for (Index k = 0; k < 6; ++k)
    EXPECT_NEAR(s.eigenvalues(k).real(), 0.97 + 1e-7 * static_cast<double>(9 - k), 1e-9)
        << "k=" << k;
  EXPECT_NEAR(oracle_radius(M), expected, 1e-9 * expected);
  print("cluster of 10 within 1e-6", s, std::abs(s.spectral_radius - expected) / expected);
}

TEST(Spectral, NonNormalJordanLikeBlocks) {
  // A defective 0.9 (Jordan block of size 2 with a unit off-diagonal), a 3x3 Jordan block at
  // 0.85 and an upper-bidiagonal bulk: ||M|| > 1 although rho = 0.9 < 1.
  std::mt19937 g(3);
  std::uniform_real_distribution<double> U(-0.5, 0.5);
  std::vector<Eigen::MatrixXd> blocks;
  Eigen::MatrixXd J2(2, 2), J3(3, 3);
  J2 << 0.9, 1, 0, 0.9;
  J3 << 0.85, 1, 0, 0, 0.85, 1, 0, 0, 0.85;
  blocks.push_back(J2);
  blocks.push_back(J3);
  for (int b = 0; b < (kSanitized ? 8 : 30); ++b) {
    Eigen::MatrixXd T = Eigen::MatrixXd::Zero(10, 10);
    for (int i = 0; i < 10; ++i) T(i, i) = U(g);
    for (int i = 0; i + 1 < 10; ++i) T(i, i + 1) = 0.3;
    blocks.push_back(T);
  }
  const Sparse D = block_diagonal(blocks);
  const Sparse M = similar(D, g);
  EXPECT_GT(Eigen::MatrixXd(D).operatorNorm(), 1.5);
  const auto s = dmpc::spectral_radius(M, sparse_options());
  ASSERT_TRUE(s.converged) << s.note;
  // A defective eigenvalue is sensitive to the square root of the perturbation (dense too).
  EXPECT_NEAR(s.spectral_radius, 0.9, 1e-6);
  EXPECT_LT(s.spectral_radius, 1.0);
  EXPECT_NEAR(oracle_radius(M), 0.9, 1e-6);
  // Upper triangular as it stands: the dense oracle reads the diagonal off exactly.
  EXPECT_NEAR(oracle_radius(D), 0.9, 1e-15);
  const auto t = dmpc::spectral_radius(D, sparse_options());
  ASSERT_TRUE(t.converged) << t.note;
  EXPECT_NEAR(t.spectral_radius, 0.9, 1e-6);
  print("non-normal, similar", s, std::abs(s.spectral_radius - 0.9) / 0.9);
  print("non-normal, triangular", t, std::abs(t.spectral_radius - 0.9) / 0.9);
}

TEST(Spectral, LargeDiagonalSparseOnly) {
  const Index n = 20000;
  std::mt19937 g(5);
  std::uniform_real_distribution<double> U(-0.8, 0.8);
  Eigen::VectorXd d(n);
  for (Index i = 0; i < n; ++i) d(i) = U(g);
  const double top[] = {-0.995, 0.99, 0.97, 0.95, 0.93, 0.91, 0.89, 0.87};
  for (int k = 0; k < 8; ++k) d(static_cast<Index>(k) * 2477 + 13) = top[k];
  Sparse M(n, n);
  std::vector<Triplet> t;
  for (Index i = 0; i < n; ++i) t.emplace_back(i, i, d(i));
  M.setFromTriplets(t.begin(), t.end());
  const auto s = dmpc::spectral_radius(M);  // Auto: too large for dense
  EXPECT_EQ(s.method, EigenMethod::Sparse);
  ASSERT_TRUE(s.converged) << s.note;
  EXPECT_NEAR(s.spectral_radius, 0.995, 1e-9 * 0.995);
  EXPECT_NEAR(s.eigenvalues(0).real(), -0.995, 1e-9);  // the modulus decides, not the sign
  for (int k = 1; k < 6; ++k) EXPECT_NEAR(s.eigenvalues(k).real(), top[k], 1e-9) << "k=" << k;
  EXPECT_EQ(s.nonzeros, n);
  EXPECT_LE(s.residual, 1e-10 * 0.995 * (1 + 1e-6));
  print("diagonal n=20000", s, std::abs(s.spectral_radius - 0.995) / 0.995);
  // Stopped early: M is normal, so an eigenvalue lies within `residual` of the estimate.
  SpectralOptions early = sparse_options();
  early.max_iterations = 1;
  early.krylov_retries = 0;
  early.krylov_dimension = 14;
  early.loosest_tolerance = early.tolerance;  // no tolerance ladder: max_iterations is the budget
  const auto e = dmpc::spectral_radius(M, early);
  EXPECT_FALSE(e.converged);
  EXPECT_GT(e.residual, 0);
  double nearest = 1e300;
  for (Index i = 0; i < n; ++i)
    nearest = std::min(nearest, std::abs(Complex(d(i)) - e.eigenvalues(0)));
  EXPECT_LE(nearest, e.residual * (1 + 1e-9) + 1e-14);
  std::cout << "[measure] diagonal n=20000 stopped after 1 restart (ncv=14): estimate "
            << e.spectral_radius << ", residual " << e.residual << ", nearest eigenvalue at "
            << nearest << "\n";
  // Dense would need about 6 n^2 doubles (19.2 GB): refused under the default limit.
  SpectralOptions dense;
  dense.method = EigenMethod::Dense;
  try {
    dmpc::spectral_radius(M, dense);
    ADD_FAILURE() << "dense n=20000 ran";
  } catch (const dmpc::InvalidArgument& err) {
    EXPECT_EQ(err.field(), "method");
  }
}

TEST(Spectral, RefusedDenseRequestNamesTheField) {
  std::mt19937 g(1);
  const Sparse M = random_sparse(100, 3, g);
  SpectralOptions o;
  o.method = EigenMethod::Dense;
  o.dense_memory_limit_bytes = 1e4;
  try {
    dmpc::spectral_radius(M, o);
    FAIL() << "a dense request over the memory limit ran";
  } catch (const dmpc::InvalidArgument& e) {
    EXPECT_EQ(e.field(), "method");
    const std::string what = e.what();
    EXPECT_NE(what.find("480000 bytes"), std::string::npos) << what;  // 6 * 100^2 * 8
    EXPECT_NE(what.find("dense_memory_limit_bytes"), std::string::npos) << what;
  }
  EXPECT_DOUBLE_EQ(dmpc::dense_memory_bytes(100, sizeof(double)), 480000.0);
  // Auto under the same limit goes sparse instead of refusing.
  o.method = EigenMethod::Auto;
  const auto s = dmpc::spectral_radius(M, o);
  EXPECT_EQ(s.method, EigenMethod::Sparse);
  EXPECT_TRUE(s.converged);
  EXPECT_NEAR(s.spectral_radius, oracle_radius(M), 1e-9 * s.spectral_radius);
}

TEST(Spectral, NonConvergenceIsReportedWithAFiniteEstimate) {
  std::mt19937 g(2);
  const Sparse M = random_sparse(2000, 3, g);  // needs tens of restarts
  const auto full = dmpc::spectral_radius(M, sparse_options());
  ASSERT_TRUE(full.converged) << full.note;
  for (Index retries : {0, 1}) {
    SpectralOptions o = sparse_options();
    o.max_iterations = 1;
    o.krylov_retries = retries;
    o.loosest_tolerance = o.tolerance;  // no ladder: the tighter rungs would get 30 restarts
    const auto s = dmpc::spectral_radius(M, o);
    EXPECT_EQ(s.method, EigenMethod::Sparse);
    EXPECT_FALSE(s.converged);
    EXPECT_LT(s.converged_eigenvalues, 6);
    EXPECT_TRUE(std::isfinite(s.spectral_radius));
    EXPECT_GT(s.spectral_radius, 0);
    ASSERT_EQ(s.eigenvalues.size(), 6);
    EXPECT_DOUBLE_EQ(std::abs(s.eigenvalues(0)), s.spectral_radius);
    EXPECT_NE(s.note.find("did not converge"), std::string::npos) << s.note;
    EXPECT_EQ(s.note.find("larger ncv") != std::string::npos, retries > 0) << s.note;
    EXPECT_EQ(s.iterations,
              2 * (1 + retries));  // per attempt: 1 restart + the initial factorization
    std::cout << "[measure] max_iterations=1, krylov_retries=" << retries << ": estimate "
              << std::setprecision(12) << s.spectral_radius << " vs converged "
              << full.spectral_radius << " (" << full.iterations << " iterations); note: " << s.note
              << "\n";
  }
}

TEST(Spectral, FloatAgreesWithTheDoubleOracle) {
  std::mt19937 g(9);
  for (Index n : {Index(80), kSanitized ? Index(120) : Index(250)}) {
    const Sparse M = random_sparse(n, 4, g);
    const double rho = oracle_radius(M);
    const dmpc::SparseMatrix<float> Mf = M.cast<float>();
    const auto s = dmpc::spectral_radius(Mf, sparse_options());
    ASSERT_TRUE(s.converged) << s.note;
    EXPECT_NE(s.note.find("tolerance raised"), std::string::npos) << s.note;
    EXPECT_NEAR(s.spectral_radius, rho, 1e-4 * rho) << "n=" << n;
    SpectralOptions dense;
    dense.method = EigenMethod::Dense;
    const auto d = dmpc::spectral_radius(Mf, dense);
    EXPECT_NEAR(d.spectral_radius, rho, 1e-4 * rho);
    std::cout << "[measure] float n=" << n << ": iterations=" << s.iterations << " relative error "
              << std::abs(static_cast<double>(s.spectral_radius) - rho) / rho << "\n";
  }
}

TEST(Spectral, SmallEmptyAndZeroMatrices) {
  // n = 0
  const auto e = dmpc::spectral_radius(Sparse(0, 0), sparse_options());
  EXPECT_TRUE(e.converged);
  EXPECT_EQ(e.spectral_radius, 0);
  EXPECT_EQ(e.eigenvalues.size(), 0);
  // Too small for the Krylov solver (nev = 6 needs n >= 9): dense, saying so.
  std::mt19937 g(4);
  for (Index n : {1, 2, 5, 8}) {
    const Sparse M = random_sparse(n, 2, g) +
                     Sparse(Eigen::VectorXd::Constant(n, 0.5).asDiagonal());
    const auto s = dmpc::spectral_radius(M, sparse_options());
    EXPECT_EQ(s.method, EigenMethod::Dense) << "n=" << n;
    EXPECT_NE(s.note.find("too small"), std::string::npos) << s.note;
    EXPECT_TRUE(s.converged);
    EXPECT_NEAR(s.spectral_radius, oracle_radius(M), 1e-12 * (1 + s.spectral_radius));
  }
  // n = 9 is the smallest sparse run (ncv = n: the whole space).
  const Sparse M9 = random_sparse(9, 3, g) + Sparse(Eigen::VectorXd::Constant(9, 0.5).asDiagonal());
  const auto s9 = dmpc::spectral_radius(M9, sparse_options());
  EXPECT_EQ(s9.method, EigenMethod::Sparse);
  EXPECT_TRUE(s9.converged) << s9.note;
  EXPECT_NEAR(s9.spectral_radius, oracle_radius(M9), 1e-9 * s9.spectral_radius);
  // Zero matrix, with and without stored zeros.
  for (Index n : {3, 100, 5000}) {
    Sparse Z(n, n);
    Z.insert(0, n - 1) = 0.0;
    const auto z = dmpc::spectral_radius(Z, sparse_options());
    EXPECT_TRUE(z.converged);
    EXPECT_EQ(z.spectral_radius, 0);
    EXPECT_TRUE(z.eigenvalues.size() > 0 && z.eigenvalues.cwiseAbs().maxCoeff() == 0);
    EXPECT_TRUE(dmpc::spectral_radius(Sparse(n, n)).converged);
  }
  // A nilpotent (strictly upper triangular) matrix: rho = 0.
  Sparse N(50, 50);
  for (Index i = 0; i + 1 < 50; ++i) N.insert(i, i + 1) = 1.0;
  const auto nil = dmpc::spectral_radius(N, sparse_options());
  // A 50x50 Jordan block at 0 perturbed by tol = 1e-10 has eigenvalues of modulus
  // tol^(1/50) = 0.63: the Krylov answer can be no better than that, and errs on the safe side.
  EXPECT_LT(nil.spectral_radius, 1.1 * std::pow(1e-10, 1.0 / 50));
  std::cout << "[measure] nilpotent 50x50 shift: sparse rho=" << nil.spectral_radius
            << " converged=" << nil.converged << " (exact: 0)\n";
  EXPECT_LT(dmpc::spectral_radius(N).spectral_radius, 1e-6);  // dense QR: triangular, exact
}

TEST(Spectral, BadInputNamesTheField) {
  auto field = [](auto f) {
    try {
      f();
    } catch (const dmpc::InvalidArgument& e) {
      return e.field();
    }
    return std::string("(no throw)");
  };
  std::mt19937 g(6);
  const Sparse M = random_sparse(30, 3, g);
  EXPECT_EQ(field([&] { dmpc::spectral_radius(Sparse(3, 4)); }), "matrix");
  Sparse bad = M;
  bad.coeffRef(2, 3) = std::nan("");
  EXPECT_EQ(field([&] { dmpc::spectral_radius(bad); }), "matrix");
  SpectralOptions o;
  o.eigenvalues = 0;
  EXPECT_EQ(field([&] { dmpc::spectral_radius(M, o); }), "options.eigenvalues");
  o = {};
  o.krylov_dimension = 7;
  EXPECT_EQ(field([&] { dmpc::spectral_radius(M, o); }), "options.krylov_dimension");
  o = {};
  o.max_iterations = 0;
  EXPECT_EQ(field([&] { dmpc::spectral_radius(M, o); }), "options.max_iterations");
  o = {};
  o.tolerance = 0;
  EXPECT_EQ(field([&] { dmpc::spectral_radius(M, o); }), "options.tolerance");
  EXPECT_EQ(field([&] { dmpc::dense_spectral_radius(Eigen::MatrixXd(2, 3)); }), "matrix");
  EXPECT_STREQ(dmpc::to_string(EigenMethod::Sparse), "sparse");
  EXPECT_STREQ(dmpc::to_string(EigenMethod::Dense), "dense");
  EXPECT_STREQ(dmpc::to_string(EigenMethod::Auto), "auto");
}

TEST(Spectral, SortedEigenvaluesIsTheDenseOracle) {
  std::mt19937 g(8);
  const Sparse M = random_sparse(60, 4, g);
  const auto ev = dmpc::sorted_eigenvalues<double>(Eigen::MatrixXd(M));
  const auto ref = oracle(Eigen::MatrixXd(M));
  ASSERT_EQ(static_cast<size_t>(ev.size()), ref.size());
  for (Index k = 0; k + 1 < ev.size(); ++k) EXPECT_GE(std::abs(ev(k)), std::abs(ev(k + 1)));
  for (Index k = 0; k < ev.size(); ++k)
    EXPECT_NEAR(std::abs(ev(k)), std::abs(ref[static_cast<size_t>(k)]), 1e-12);
  const auto d = dmpc::dense_spectral_radius<double>(Eigen::MatrixXd(M));
  EXPECT_EQ(d.eigenvalues.size(), 60);
  EXPECT_DOUBLE_EQ(d.spectral_radius, std::abs(ev(0)));
}

// check_stability: the sparse path (closed_loop_sparse) against the dense one
// (closed_loop_matrix) on real controllers.
dmpc::CoupledModel<double> ring(Index N, double coupling) {
  std::vector<dmpc::Subsystem<double>> subs(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    s.A = Eigen::MatrixXd(2, 2);
    s.A << 0.9 + 0.05 * std::sin(double(i)), 0.1, 0.0, 0.85 + 0.05 * std::cos(double(i));
    s.C = Eigen::MatrixXd(1, 2);
    s.C << 1.0, 0.0;
    Eigen::MatrixXd own(2, 1), other(2, 1);
    own << 0.5, 0.1;
    other << 0.0, coupling;
    s.couplings.push_back({i, own});
    s.couplings.push_back({(i + 1) % N, other});
    s.couplings.push_back({(i + N - 1) % N, -other});
    std::sort(s.couplings.begin(), s.couplings.end(),
              [](const auto& a, const auto& b) { return a.from < b.from; });
  }
  return dmpc::make_model(std::move(subs), 1.0);
}

TEST(Spectral, CheckStabilitySparseAgreesWithDense) {
  const auto small = dmpc_test::three_subsystems();
  const auto big = ring(kSanitized ? 15 : 40, 0.3);
  for (const auto* m : {&small, &big}) {
    const auto t = dmpc::Tuning<double>::uniform(
        *m, {.horizon = dmpc::Horizon::make(10, 3), .move_weight = 0.1, .beta = 0.7});
    for (auto scheme :
         {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      const auto c = dmpc::make_controller(*m, t, scheme);
      SpectralOptions o;
      o.method = EigenMethod::Dense;
      const auto d = dmpc::check_stability(*c, o);
      o.method = EigenMethod::Sparse;
      const auto s = dmpc::check_stability(*c, o);
      const auto a = dmpc::check_stability(*c);  // Auto: dense at these sizes
      const char* name = dmpc::to_string(scheme);
      EXPECT_EQ(d.method, EigenMethod::Dense) << name;
      EXPECT_EQ(a.method, EigenMethod::Dense) << name;
      EXPECT_EQ(d.closed_loop.rows(), d.dimension) << name;
      EXPECT_EQ(a.closed_loop.rows(), a.dimension) << name;
      EXPECT_EQ(d.eigenvalues.size(), d.dimension) << name;
      EXPECT_TRUE(d.converged && s.converged) << name << ": " << s.note;
      EXPECT_EQ(s.dimension, d.dimension);
      EXPECT_EQ(s.nonzeros, d.nonzeros);
      EXPECT_GT(s.nonzeros, 0);
      EXPECT_NEAR(a.spectral_radius, d.spectral_radius, 1e-12);
      EXPECT_EQ(d.stable, d.spectral_radius < 1.0);
      if (s.method == EigenMethod::Sparse) {
        EXPECT_EQ(s.closed_loop.size(), 0) << name;  // the dense matrix is never built
        EXPECT_EQ(s.eigenvalues.size(), 6) << name;
        EXPECT_GT(s.iterations, 0);
      } else {
        EXPECT_NE(s.note.find("too small"), std::string::npos) << s.note;
      }
      EXPECT_NEAR(s.spectral_radius, d.spectral_radius, 1e-9 * d.spectral_radius) << name;
      EXPECT_EQ(s.stable, d.stable) << name;
      std::cout << "[measure] check_stability " << name << " n=" << s.dimension
                << " nnz=" << s.nonzeros << " method=" << dmpc::to_string(s.method)
                << " iterations=" << s.iterations << " rho=" << std::setprecision(12)
                << s.spectral_radius << " dense rho=" << d.spectral_radius << "\n";
      // Not converged: never certified stable.
      o.max_iterations = 1;
      o.krylov_retries = 0;
      o.tolerance = 1e-14;
      const auto u = dmpc::check_stability(*c, o);
      if (!u.converged) {
        EXPECT_FALSE(u.stable);
      }
    }
    // A refused dense request names the field; Auto under the same limit goes sparse.
    const auto c = dmpc::make_controller(*m, t, dmpc::Scheme::PlanningSet);
    SpectralOptions o;
    o.method = EigenMethod::Dense;
    o.dense_memory_limit_bytes = 100;
    try {
      dmpc::check_stability(*c, o);
      ADD_FAILURE() << "dense over the limit ran";
    } catch (const dmpc::InvalidArgument& e) {
      EXPECT_EQ(e.field(), "method");
    }
    o.method = EigenMethod::Auto;
    const auto r = dmpc::check_stability(*c, o);
    EXPECT_EQ(r.closed_loop.size(), r.method == EigenMethod::Dense ? r.dimension * r.dimension : 0);
  }
}

}  // namespace
