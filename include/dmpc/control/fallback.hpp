// What the plant applies to an input whose controller is silent (issue 13, part 4: the
// dead-controller policy), and the moves that follow from it, which the surviving controllers
// take as a known input (LocalController::declare_dead).
#pragma once

#include <dmpc/core/types.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>

namespace dmpc {

/// The fallback of one subsystem's inputs, in the controller's input units (those of u_i and of
/// Bounds::u_min / u_max). The plant and the survivors apply the same rule (next_input) to the
/// input the plant applied last, so that the survivors know the dead input's future exactly:
///   Hold:      u(k) = u(k-1)                                   (du = 0)
///   SafeValue: u(k) = value                                    (one jump, then du = 0)
///   Ramp:      u(k) = u(k-1) + clamp(value - u(k-1), -rate, rate), per entry
/// A ramp is given by its rate (per sample) so that the rule depends on u(k-1) alone: a
/// survivor that reads the applied input needs nothing else. ramp_over() picks the rate that
/// covers a given distance in a given number of samples.
template <typename Scalar>
struct InputFallback {
  /// The three rules.
  enum class Kind {
    Hold,       ///< hold the last input (the default, and the plant's behaviour before a death)
    SafeValue,  ///< apply `value` at once
    Ramp,       ///< move to `value` at `rate` per sample per entry
  };
  Kind kind = Kind::Hold;  ///< which rule
  Vector<Scalar> value;    ///< n_ui entries (SafeValue, Ramp); empty for Hold
  Vector<Scalar> rate;     ///< n_ui entries > 0 (Ramp); empty otherwise

  /// Hold the last input.
  static InputFallback hold() { return {}; }
  /// Apply `value` at once. Throws InvalidArgument naming `field` + ".value" if not finite.
  static InputFallback safe_value(Vector<Scalar> value, const std::string& field = "fallback") {
    InputFallback f;
    f.kind = Kind::SafeValue;
    f.value = std::move(value);
    f.validate(f.value.size(), {}, {}, field);
    return f;
  }
  /// Ramp to `value` at `rate` per sample (every entry finite and > 0). Throws
  /// InvalidArgument naming `field` + ".value" or ".rate".
  static InputFallback ramp(Vector<Scalar> value, Vector<Scalar> rate,
                            const std::string& field = "fallback") {
    InputFallback f;
    f.kind = Kind::Ramp;
    f.value = std::move(value);
    f.rate = std::move(rate);
    f.validate(f.value.size(), {}, {}, field);
    return f;
  }
  /// A ramp from `from` to `value` in `samples` samples (>= 1): per entry, rate_r =
  /// |value_r - from_r| / samples (an entry that does not move gets a tiny positive rate).
  static InputFallback ramp_over(Vector<Scalar> value, const Vector<Scalar>& from, Index samples,
                                 const std::string& field = "fallback") {
    if (samples < 1) throw InvalidArgument(field + ".samples", "must be >= 1");
    detail::require_length(from.size(), value.size(), (field + ".from").c_str());
    Vector<Scalar> rate(value.size());
    for (Index r = 0; r < value.size(); ++r)
      rate(r) = std::max(std::abs(value(r) - from(r)) / static_cast<Scalar>(samples),
                         std::numeric_limits<Scalar>::min());
    return ramp(std::move(value), std::move(rate), field);
  }

  /// The fallback in NewScalar: the kind copied, `value` and `rate` converted entry by entry.
  /// Throws InvalidArgument naming `field` + ".value" or ".rate" when a finite entry
  /// overflows NewScalar or a nonzero one underflows to 0 (a tiny ramp rate, say).
  template <typename NewScalar>
  InputFallback<NewScalar> cast(const std::string& field = "fallback") const {
    InputFallback<NewScalar> f;
    switch (kind) {
      case Kind::Hold: f.kind = InputFallback<NewScalar>::Kind::Hold; break;
      case Kind::SafeValue: f.kind = InputFallback<NewScalar>::Kind::SafeValue; break;
      case Kind::Ramp: f.kind = InputFallback<NewScalar>::Kind::Ramp; break;
    }
    f.value = detail::convert_matrix<NewScalar>(value, field + ".value");
    f.rate = detail::convert_matrix<NewScalar>(rate, field + ".rate");
    return f;
  }

  /// True for Hold: the dead input's moves are all zero.
  bool holds() const { return kind == Kind::Hold; }

  /// Entry r of the input the plant applies after it applied `last` (the rule above).
  Scalar next_entry(Scalar last, Index r) const {
    switch (kind) {
      case Kind::SafeValue: return value(r);
      case Kind::Ramp: return last + std::clamp(value(r) - last, -rate(r), rate(r));
      case Kind::Hold: break;
    }
    return last;
  }
  /// The input the plant applies after `last`, the input it applied last. `next` may be
  /// `last`. Sizes are the caller's (validate()).
  void next_input(const Eigen::Ref<const Vector<Scalar>>& last,
                  Eigen::Ref<Vector<Scalar>> next) const {
    for (Index r = 0; r < last.size(); ++r) next(r) = next_entry(last(r), r);
  }
  /// The moves du(k), ..., du(k+count-1) that follow from u(k-1) = `last`, stacked (count *
  /// n_ui numbers into `moves`): the rule rolled out; zeros for Hold. Allocation-free.
  void known_moves(const Eigen::Ref<const Vector<Scalar>>& last, Index count,
                   Eigen::Ref<Vector<Scalar>> moves) const {
    const Index n = last.size();
    for (Index r = 0; r < n; ++r) {
      Scalar u = last(r);
      for (Index l = 0; l < count; ++l) {
        const Scalar next = next_entry(u, r);
        moves(l * n + r) = next - u;
        u = next;
      }
    }
  }

  /// Checks the fallback against a subsystem's input count and, when given, its input
  /// bounds (the value must lie within them). Throws InvalidArgument naming `field`.
  void validate(Index inputs, const Vector<Scalar>& u_min, const Vector<Scalar>& u_max,
                const std::string& field) const {
    if (kind == Kind::Hold) return;
    detail::require_length(value.size(), inputs, (field + ".value").c_str());
    detail::require_finite(value, field + ".value");
    if (kind == Kind::Ramp) {
      detail::require_length(rate.size(), inputs, (field + ".rate").c_str());
      for (Index r = 0; r < rate.size(); ++r)
        if (!(rate(r) > Scalar(0)) || !std::isfinite(static_cast<double>(rate(r))))
          throw InvalidArgument(detail::indexed(field + ".rate", r), "must be finite and > 0");
    }
    for (Index r = 0; r < inputs; ++r) {
      if (u_min.size() == inputs && value(r) < u_min(r))
        throw InvalidArgument(detail::indexed(field + ".value", r),
                              "is below the input's lower bound u_min");
      if (u_max.size() == inputs && value(r) > u_max(r))
        throw InvalidArgument(detail::indexed(field + ".value", r),
                              "is above the input's upper bound u_max");
    }
  }
};

}  // namespace dmpc
