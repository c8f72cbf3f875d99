// The building plant, see building.hpp for units and conventions and docs/building_plant.md.
#include <dmpc/plants/building.hpp>

#include <Eigen/SparseCholesky>

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <utility>

namespace dmpc {
namespace plants {
namespace building {

namespace {

constexpr double kSecondsPerHour = 3600.0;
constexpr double kHoursPerDay = 24.0;
constexpr double kPi = 3.14159265358979323846;

std::string num(double v) {
  std::ostringstream s;
  s.precision(12);
  s << v;
  return s.str();
}

void require_positive(double v, const std::string& field) {
  if (!std::isfinite(v)) throw InvalidArgument(field, "is not finite (" + num(v) + ")");
  if (!(v > 0.0)) throw InvalidArgument(field, "must be > 0, is " + num(v));
}

void require_finite(double v, const std::string& field) {
  if (!std::isfinite(v)) throw InvalidArgument(field, "is not finite (" + num(v) + ")");
}

void require_range(double v, double lo, double hi, bool hi_open, const std::string& field) {
  require_finite(v, field);
  if (v < lo || v > hi || (hi_open && v == hi))
    throw InvalidArgument(field, "must be in [" + num(lo) + ", " + num(hi) + (hi_open ? ")" : "]") +
                                     ", is " + num(v));
}

double hours(double Ts_seconds) {
  if (!(std::isfinite(Ts_seconds) && Ts_seconds > 0.0))
    throw InvalidArgument("Ts_seconds",
                          "must be a finite sample time > 0 s, is " + num(Ts_seconds));
  return Ts_seconds / kSecondsPerHour;
}

double hour_of_day(double t_hours) {
  require_finite(t_hours, "t_hours");
  double h = std::fmod(t_hours, kHoursPerDay);
  if (h < 0.0) h += kHoursPerDay;
  return h >= kHoursPerDay ? 0.0 : h;  // fmod of a tiny negative time can round up to 24
}

void require_zone(const Layout& layout, Index zone) {
  layout.validate();
  if (zone < 0 || zone >= layout.zones())
    throw InvalidArgument("zone", "must be in [0, " + std::to_string(layout.zones()) + "), is " +
                                      std::to_string(zone));
}

// The grid neighbours of a (validated) zone, sorted: north, west, east, south.
template <typename F>
void for_each_neighbour(const Layout& l, Index zone, F&& f) {
  const Index r = zone / l.cols, c = zone % l.cols;
  if (r > 0) f(zone - l.cols);
  if (c > 0) f(zone - 1);
  if (c + 1 < l.cols) f(zone + 1);
  if (r + 1 < l.rows) f(zone + l.cols);
}

Index neighbour_count(const Layout& l, Index zone) {
  Index n = 0;
  for_each_neighbour(l, zone, [&n](Index) { ++n; });
  return n;
}

// The conductances of a zone with `neighbours` grid neighbours [kW/K].
struct ZoneConductances {
  double zone_outdoor;  // K_zo,i = K_v + e_i K_win
  double wall_outdoor;  // K_wo,i = K_r + e_i K_f
};
ZoneConductances conductances(const Parameters& p, Index neighbours) {
  const auto e = static_cast<double>(4 - neighbours);
  return {p.ventilation_conductance + e * p.window_conductance,
          p.roof_floor_conductance + e * p.facade_conductance};
}

}  // namespace

// ---------------------------------------------------------------------------------------------

Layout Layout::line(Index n) { return grid(1, n); }

Layout Layout::grid(Index rows, Index cols) {
  Layout l;
  l.rows = rows;
  l.cols = cols;
  l.validate();
  return l;
}

void Layout::validate() const {
  if (rows < 1) throw InvalidArgument("layout.rows", "must be >= 1, is " + std::to_string(rows));
  if (cols < 1) throw InvalidArgument("layout.cols", "must be >= 1, is " + std::to_string(cols));
  detail::checked_product(detail::checked_product(rows, cols, "layout"), 2, "layout");
}

void Parameters::validate() const {
  require_positive(zone_capacity, "params.zone_capacity");
  require_positive(wall_capacity, "params.wall_capacity");
  require_positive(zone_wall_conductance, "params.zone_wall_conductance");
  require_positive(facade_conductance, "params.facade_conductance");
  require_positive(roof_floor_conductance, "params.roof_floor_conductance");
  require_positive(window_conductance, "params.window_conductance");
  require_positive(ventilation_conductance, "params.ventilation_conductance");
  require_positive(interior_wall_conductance, "params.interior_wall_conductance");
  require_positive(heater_max, "params.heater_max");
  require_finite(outdoor_mean, "params.outdoor_mean");
  require_range(outdoor_amplitude, 0.0, std::numeric_limits<double>::max(), false,
                "params.outdoor_amplitude");
  require_range(outdoor_coldest_hour, 0.0, kHoursPerDay, true, "params.outdoor_coldest_hour");
  require_range(occupied_start_hour, 0.0, kHoursPerDay, false, "params.occupied_start_hour");
  require_range(occupied_end_hour, 0.0, kHoursPerDay, false, "params.occupied_end_hour");
  if (!(occupied_end_hour > occupied_start_hour))
    throw InvalidArgument("params.occupied_end_hour", "must be > occupied_start_hour (" +
                                                          num(occupied_start_hour) + "), is " +
                                                          num(occupied_end_hour));
  require_finite(comfort_lower, "params.comfort_lower");
  require_finite(comfort_upper, "params.comfort_upper");
  if (!(comfort_upper > comfort_lower))
    throw InvalidArgument("params.comfort_upper", "must be > comfort_lower (" + num(comfort_lower) +
                                                      "), is " + num(comfort_upper));
  require_finite(setback_lower, "params.setback_lower");
  require_finite(setback_upper, "params.setback_upper");
  if (setback_lower > comfort_lower)
    throw InvalidArgument("params.setback_lower", "must be <= comfort_lower (" +
                                                      num(comfort_lower) + "), is " +
                                                      num(setback_lower));
  if (setback_upper < comfort_upper)
    throw InvalidArgument("params.setback_upper", "must be >= comfort_upper (" +
                                                      num(comfort_upper) + "), is " +
                                                      num(setback_upper));
}

Index zone_index(const Layout& layout, Index r, Index c) {
  layout.validate();
  if (r < 0 || r >= layout.rows)
    throw InvalidArgument("r", "must be in [0, " + std::to_string(layout.rows) + "), is " +
                                   std::to_string(r));
  if (c < 0 || c >= layout.cols)
    throw InvalidArgument("c", "must be in [0, " + std::to_string(layout.cols) + "), is " +
                                   std::to_string(c));
  return r * layout.cols + c;
}

std::vector<Index> neighbours(const Layout& layout, Index zone) {
  require_zone(layout, zone);
  std::vector<Index> out;
  for_each_neighbour(layout, zone, [&out](Index j) { out.push_back(j); });
  return out;
}

Index exterior_sides(const Layout& layout, Index zone) {
  require_zone(layout, zone);
  return 4 - neighbour_count(layout, zone);
}

CoupledModel<double> continuous_model(const Layout& layout, const Parameters& p) {
  layout.validate();
  p.validate();
  const Index N = layout.zones();
  const double Cz = p.zone_capacity, Cw = p.wall_capacity, Kzw = p.zone_wall_conductance,
               Kzz = p.interior_wall_conductance;
  Matrix<double> Aij = Matrix<double>::Zero(2, 2);
  Aij(0, 0) = Kzz / Cz;
  Matrix<double> B(2, 1);
  B << 1.0 / Cz, 0.0;
  Matrix<double> C(1, 2);
  C << 1.0, 0.0;
  std::vector<Subsystem<double>> subs(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) {
    auto& s = subs[static_cast<size_t>(i)];
    const Index n = neighbour_count(layout, i);
    const ZoneConductances k = conductances(p, n);
    s.A.resize(2, 2);
    s.A << -(Kzw + k.zone_outdoor + static_cast<double>(n) * Kzz) / Cz, Kzw / Cz,  //
        Kzw / Cw, -(Kzw + k.wall_outdoor) / Cw;
    s.C = C;
    s.couplings.push_back(Coupling<double>{i, B});
    s.state_couplings.reserve(static_cast<size_t>(n));
    for_each_neighbour(layout, i, [&](Index j) { s.state_couplings.push_back({j, Aij}); });
    s.F.resize(2, 1);
    s.F << k.zone_outdoor / Cz, k.wall_outdoor / Cw;
  }
  return make_model(std::move(subs));
}

CoupledModel<double> model(const Layout& layout, const Parameters& params, double Ts_seconds,
                           const ZohOptions& zoh) {
  const double Ts = hours(Ts_seconds);
  const CoupledModel<double> c = continuous_model(layout, params);
  const CoupledModel<double> d = discretize_zoh(c, Ts, zoh);
  const Index N = c.subsystems();
  std::vector<Subsystem<double>> subs(static_cast<size_t>(N));
  for (Index i = 0; i < N; ++i) subs[static_cast<size_t>(i)] = d.subsystem(i);

  // The exponential of the same nodes discretize_zoh used for zone i: the whole building
  // (Exact), or the zones within zoh.hops state-coupling steps (Neighbours), with the outdoor
  // temperature as one column acting on all of them. From it, for each zone i of `rows`:
  //  * F_d,i: the response of x_i to that column (the own and the neighbourhood's F blocks);
  //  * Neighbours only: every block Phi_ij the pattern drops (j not a neighbour of i) is added
  //    to the kept blocks of the common neighbours k of i and j, shared equally (to A_d,ii when
  //    there is none, a zone more than two walls away): T_j is taken as T_k; and the heat the
  //    local exponential loses at the neighbourhood's edge to the diagonal of A_d,ii. Each row
  //    of [A_d, F_d] then sums to one, as in the exact ZOH: no heat is lost by the pattern.
  const bool lump = zoh.pattern == ZohPattern::Neighbours;
  std::vector<Index> common;
  auto local_zoh = [&](const std::vector<Index>& nodes, const std::vector<Index>& rows) {
    const auto n = static_cast<Index>(nodes.size());
    Matrix<double> Ac = Matrix<double>::Zero(2 * n, 2 * n), Fc(2 * n, 1);
    auto local = [&nodes](Index j) {
      const auto it = std::lower_bound(nodes.begin(), nodes.end(), j);
      return (it != nodes.end() && *it == j) ? static_cast<Index>(it - nodes.begin()) : Index(-1);
    };
    for (Index a = 0; a < n; ++a) {
      const auto& s = c.subsystem(nodes[static_cast<size_t>(a)]);
      Ac.block(2 * a, 2 * a, 2, 2) = s.A;
      for (const auto& sc : s.state_couplings) {
        const Index b = local(sc.from);
        if (b >= 0) Ac.block(2 * a, 2 * b, 2, 2) = sc.A;
      }
      Fc.block(2 * a, 0, 2, 1) = s.F;
    }
    const DiscreteSystem<double> e = discretize_zoh<double>(Ac, Fc, Ts);
    for (Index i : rows) {
      auto& sub = subs[static_cast<size_t>(i)];
      const Index a = local(i);
      sub.F = e.B.block(2 * a, 0, 2, 1);
      if (!lump) continue;
      for (Index b = 0; b < n; ++b) {
        const Index j = nodes[static_cast<size_t>(b)];
        if (j == i || c.coupled(i, j)) continue;
        const Matrix<double> dropped = e.A.block(2 * a, 2 * b, 2, 2);
        common.clear();
        for (Index k : c.graph().in(i))
          if (c.coupled(j, k)) common.push_back(k);
        if (common.empty()) {
          sub.A += dropped;
          continue;
        }
        const double share = 1.0 / static_cast<double>(common.size());
        Index added = 0;
        for (auto& sc : sub.state_couplings)  // sorted by from, as common is
          if (std::binary_search(common.begin(), common.end(), sc.from)) {
            sc.A += share * dropped;
            ++added;
          }
        // A neighbour block the ZOH left out (never for this plant): its share to A_d,ii.
        sub.A += static_cast<double>(static_cast<Index>(common.size()) - added) * share * dropped;
      }
      // What the local exponential loses at the edge of the neighbourhood (of order Ts^3: the
      // zones beyond it are cut off) to the diagonal: the zones beyond are taken as at T_i.
      Vector<double> sum = sub.A.rowwise().sum() + sub.F;
      for (const auto& sc : sub.state_couplings) sum += sc.A.rowwise().sum();
      for (Index r = 0; r < 2; ++r) sub.A(r, r) += 1.0 - sum(r);
    }
  };
  if (zoh.pattern == ZohPattern::Exact) {
    std::vector<Index> all(static_cast<size_t>(N));
    for (Index i = 0; i < N; ++i) all[static_cast<size_t>(i)] = i;
    local_zoh(all, all);
  } else {
    // The same neighbourhood as discretize_zoh.
    StateNeighbourhood<double> near(c);
    for (Index i = 0; i < N; ++i) {
      const auto& nodes = near.of(i, zoh.hops);
      local_zoh(nodes, std::vector<Index>{i});
    }
  }
  return make_model(std::move(subs), Ts);
}

double outdoor_temperature(double t_hours, const Parameters& params) {
  params.validate();
  const double h = hour_of_day(t_hours);
  return params.outdoor_mean -
         params.outdoor_amplitude *
             std::cos(2.0 * kPi * (h - params.outdoor_coldest_hour) / kHoursPerDay);
}

ComfortBand comfort_band(double t_hours, const Parameters& params) {
  params.validate();
  const double h = hour_of_day(t_hours);
  if (h >= params.occupied_start_hour && h < params.occupied_end_hour)
    return {params.comfort_lower, params.comfort_upper};
  return {params.setback_lower, params.setback_upper};
}

std::vector<Bounds<double>> bounds(const Layout& layout, const Parameters& params,
                                   std::optional<double> t_hours) {
  layout.validate();
  params.validate();
  const ComfortBand band = t_hours ? comfort_band(*t_hours, params)
                                   : ComfortBand{params.comfort_lower, params.comfort_upper};
  Bounds<double> b;
  b.u_min = Vector<double>::Constant(1, 0.0);
  b.u_max = Vector<double>::Constant(1, params.heater_max);
  b.y_min = Vector<double>::Constant(1, band.lower);
  b.y_max = Vector<double>::Constant(1, band.upper);
  return std::vector<Bounds<double>>(static_cast<size_t>(layout.zones()), b);
}

Eigen::VectorXd steady_state(const Layout& layout, const Parameters& p, double T_out,
                             const Eigen::VectorXd& q) {
  layout.validate();
  p.validate();
  require_finite(T_out, "T_out");
  const Index N = layout.zones();
  if (q.size() != N)
    throw InvalidArgument("q", "must have one power per zone (" + std::to_string(N) + "), has " +
                                   std::to_string(q.size()));
  for (Index i = 0; i < N; ++i)
    if (!std::isfinite(q(i)))
      throw InvalidArgument("q", "entry " + std::to_string(i) + " is not finite");
  // Heat balance of every node: the conductance matrix K (symmetric, positive definite: every
  // zone loses heat to outdoors) times the temperatures equals the heat injected [kW].
  const double Kzw = p.zone_wall_conductance, Kzz = p.interior_wall_conductance;
  std::vector<Eigen::Triplet<double, Index>> t;
  t.reserve(static_cast<size_t>(N) * 9);
  Eigen::VectorXd rhs(2 * N);
  for (Index i = 0; i < N; ++i) {
    const Index n = neighbour_count(layout, i);
    const ZoneConductances k = conductances(p, n);
    const Index z = 2 * i, w = 2 * i + 1;
    t.emplace_back(z, z, Kzw + k.zone_outdoor + static_cast<double>(n) * Kzz);
    t.emplace_back(z, w, -Kzw);
    t.emplace_back(w, z, -Kzw);
    t.emplace_back(w, w, Kzw + k.wall_outdoor);
    for_each_neighbour(layout, i, [&](Index j) { t.emplace_back(z, 2 * j, -Kzz); });
    rhs(z) = q(i) + k.zone_outdoor * T_out;
    rhs(w) = k.wall_outdoor * T_out;
  }
  SparseMatrix<double> K(2 * N, 2 * N);
  K.setFromTriplets(t.begin(), t.end());
  Eigen::SimplicialLDLT<SparseMatrix<double>> ldlt(K);
  if (ldlt.info() != Eigen::Success)
    throw NumericalError("building::steady_state: the conductance matrix did not factorise");
  Eigen::VectorXd x = ldlt.solve(rhs);
  if (ldlt.info() != Eigen::Success || !x.allFinite())
    throw NumericalError("building::steady_state: the solve failed");
  return x;
}

double energy_kwh(const Eigen::Ref<const Eigen::MatrixXd>& power_kw, double Ts_seconds) {
  const double Ts = hours(Ts_seconds);
  if (!power_kw.allFinite()) throw InvalidArgument("power_kw", "has a non-finite entry");
  return Ts * power_kw.sum();
}

namespace {

template <typename BandAt>
double violation(const Eigen::Ref<const Eigen::MatrixXd>& T,
                 const Eigen::Ref<const Eigen::VectorXd>& t, const BandAt& band_at) {
  if (T.cols() != t.size())
    throw InvalidArgument("temperatures", "must have one column per time (" +
                                              std::to_string(t.size()) + "), has " +
                                              std::to_string(T.cols()));
  if (!T.allFinite()) throw InvalidArgument("temperatures", "has a non-finite entry");
  for (Index k = 0; k < t.size(); ++k) {
    require_finite(t(k), "t_hours");
    if (k > 0 && !(t(k) > t(k - 1)))
      throw InvalidArgument("t_hours",
                            "must be strictly increasing (entry " + std::to_string(k) + ")");
  }
  double v = 0.0;
  std::vector<double> d_prev(static_cast<size_t>(T.rows()), 0.0);
  for (Index k = 0; k < t.size(); ++k) {
    const ComfortBand b = band_at(t(k));
    for (Index i = 0; i < T.rows(); ++i) {
      const double d = std::max(0.0, b.lower - T(i, k)) + std::max(0.0, T(i, k) - b.upper);
      if (k > 0) v += 0.5 * (t(k) - t(k - 1)) * (d_prev[static_cast<size_t>(i)] + d);
      d_prev[static_cast<size_t>(i)] = d;
    }
  }
  return v;
}

}  // namespace

double comfort_violation_kelvin_hours(const Eigen::Ref<const Eigen::MatrixXd>& temperatures,
                                      const Eigen::Ref<const Eigen::VectorXd>& t_hours,
                                      const ComfortBand& band) {
  if (!std::isfinite(band.lower) || !std::isfinite(band.upper) || band.lower > band.upper)
    throw InvalidArgument("band", "must be finite with lower <= upper, is [" + num(band.lower) +
                                      ", " + num(band.upper) + "]");
  return violation(temperatures, t_hours, [&band](double) { return band; });
}

double comfort_violation_kelvin_hours(const Eigen::Ref<const Eigen::MatrixXd>& temperatures,
                                      const Eigen::Ref<const Eigen::VectorXd>& t_hours,
                                      const Parameters& params) {
  params.validate();
  return violation(temperatures, t_hours, [&params](double t) { return comfort_band(t, params); });
}

}  // namespace building
}  // namespace plants
}  // namespace dmpc
