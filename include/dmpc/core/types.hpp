// Basic aliases, the library's exception type and the input checks every factory uses.
#pragma once

#include <dmpc/core/config.hpp>

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>

/// Forces inlining of the few small functions of an online step (a plant of many controllers
/// calls them once per controller per sample).
#if defined(__GNUC__) || defined(__clang__)
#define DMPC_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define DMPC_ALWAYS_INLINE inline
#endif

/// dmpc: distributed model predictive control of N input-coupled subsystems (CMPC, DMPC and
/// CP-DMPC, W. Chen, "Improved Distributed Model Predictive Control with Control Planning Set").
namespace dmpc {

/// Sizes and indices: Eigen's signed index type.
using Index = Eigen::Index;

/// A dense, dynamic-size matrix of Scalar.
template <typename Scalar>
using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
/// A dense, dynamic-size column vector of Scalar.
template <typename Scalar>
using Vector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;

/// Thrown for every invalid argument; what() names the offending field first.
class InvalidArgument : public std::invalid_argument {
 public:
  /// what() is "dmpc: <field>: <problem>".
  InvalidArgument(const std::string& field, const std::string& problem)
      : std::invalid_argument("dmpc: " + field + ": " + problem), field_(field) {}
  /// The name of the offending field, e.g. "subsystems[1].B[0]".
  const std::string& field() const noexcept { return field_; }

 private:
  std::string field_;
};

/// Thrown when a numerical step that must succeed does not (a singular Hessian, say).
class NumericalError : public std::runtime_error {
 public:
  /// what() is "dmpc: <what>".
  explicit NumericalError(const std::string& what) : std::runtime_error("dmpc: " + what) {}
};

namespace detail {

/// T where a parameter must not take part in template argument deduction (C++20's
/// std::type_identity_t): discretize_zoh(model_float, 0.1) takes Scalar from the model alone.
template <typename T>
struct TypeIdentity {
  using type = T;  ///< T itself
};
template <typename T>
using NonDeduced = typename TypeIdentity<T>::type;

/// a * b for sizes a, b >= 0, or InvalidArgument(field) when the product overflows Index (a
/// horizon from an untrusted file times a state dimension, say): never a signed overflow.
inline Index checked_product(Index a, Index b, const char* field) {
  if (a < 0 || b < 0) throw InvalidArgument(field, "a size must be >= 0");
  if (a != 0 && b > std::numeric_limits<Index>::max() / a)
    throw InvalidArgument(field, "the size " + std::to_string(a) + " x " + std::to_string(b) +
                                     " overflows the index type");
  return a * b;
}

inline std::string dims(Index rows, Index cols) {
  std::ostringstream s;
  s << rows << "x" << cols;
  return s.str();
}

template <typename Derived>
void require_finite(const Eigen::MatrixBase<Derived>& m, const std::string& field) {
  for (Index c = 0; c < m.cols(); ++c)
    for (Index r = 0; r < m.rows(); ++r)
      if (!std::isfinite(static_cast<double>(m(r, c)))) {
        std::ostringstream s;
        s << "entry (" << r << ", " << c << ") is not finite";
        throw InvalidArgument(field, s.str());
      }
}

template <typename Derived>
void require_size(const Eigen::MatrixBase<Derived>& m, Index rows, Index cols,
                  const std::string& field) {
  if (m.rows() != rows || m.cols() != cols)
    throw InvalidArgument(field, "has size " + dims(m.rows(), m.cols()) + ", expected " +
                                     dims(rows, cols));
}

template <typename Scalar>
void require_finite_scalar(Scalar v, const std::string& field) {
  if (!std::isfinite(static_cast<double>(v))) throw InvalidArgument(field, "is not finite");
}

/// Online check of a vector's length; builds the message only when it fails.
inline void require_length(Index got, Index expected, const char* field) {
  if (got != expected)
    throw InvalidArgument(field, "has " + std::to_string(got) + " entries, expected " +
                                     std::to_string(expected));
}

inline std::string indexed(const std::string& name, Index i) {
  return name + "[" + std::to_string(i) + "]";
}

/// The name of a scalar type in error messages ("float", "double", "long double").
template <typename Scalar>
const char* scalar_name() {
  if (std::is_same<Scalar, float>::value) return "float";
  if (std::is_same<Scalar, double>::value) return "double";
  if (std::is_same<Scalar, long double>::value) return "long double";
  return "the target scalar type";
}

/// Whether `out`, the conversion of `v` to another scalar type, keeps what `v` means: a finite
/// v must stay finite (no overflow to inf) and a nonzero v nonzero (no underflow to 0).
/// Non-finite v (an infinite bound, a NaN the validators reject) convert as they are.
template <typename NewScalar, typename Scalar>
bool converts_faithfully(Scalar v, NewScalar out) {
  using std::isfinite;
  if (!isfinite(v)) return true;
  if (!isfinite(out)) return false;
  return !(v != Scalar(0) && out == NewScalar(0));
}

/// Throws InvalidArgument(field) for a value that converts_faithfully() refused; `entry` names
/// the entry of a matrix or vector ("entry (1, 0)"), empty for a scalar field.
template <typename NewScalar, typename Scalar>
[[noreturn]] void throw_unrepresentable(const std::string& field, const std::string& entry,
                                        Scalar v, NewScalar out) {
  using std::isfinite;
  std::ostringstream s;
  s.precision(6);
  if (!entry.empty()) s << entry << " = ";
  s << static_cast<long double>(v);
  if (!isfinite(out))
    s << " overflows " << scalar_name<NewScalar>() << " (largest finite value "
      << static_cast<long double>(std::numeric_limits<NewScalar>::max()) << ")";
  else
    s << " underflows to 0 in " << scalar_name<NewScalar>() << " (smallest positive value "
      << static_cast<long double>(std::numeric_limits<NewScalar>::denorm_min()) << ")";
  throw InvalidArgument(field, s.str());
}

/// v as NewScalar; throws InvalidArgument(field) when a finite v overflows or a nonzero v
/// underflows to 0 (converts_faithfully). The cast<NewScalar>() of the value types use it.
template <typename NewScalar, typename Scalar>
NewScalar convert_scalar(Scalar v, const std::string& field) {
  const NewScalar out = static_cast<NewScalar>(v);
  if (!converts_faithfully(v, out)) throw_unrepresentable(field, std::string(), v, out);
  return out;
}

/// m with every entry converted to NewScalar (Eigen's cast), checked entry by entry as in
/// convert_scalar; the error names `field` and the entry.
template <typename NewScalar, typename Derived>
Eigen::Matrix<NewScalar, Derived::RowsAtCompileTime, Derived::ColsAtCompileTime> convert_matrix(
    const Eigen::MatrixBase<Derived>& m, const std::string& field) {
  Eigen::Matrix<NewScalar, Derived::RowsAtCompileTime, Derived::ColsAtCompileTime> out =
      m.template cast<NewScalar>();
  for (Index c = 0; c < m.cols(); ++c)
    for (Index r = 0; r < m.rows(); ++r)
      if (!converts_faithfully(m(r, c), out(r, c))) {
        std::ostringstream e;
        e << "entry (" << r << ", " << c << ")";
        throw_unrepresentable(field, e.str(), m(r, c), out(r, c));
      }
  return out;
}

}  // namespace detail
}  // namespace dmpc
