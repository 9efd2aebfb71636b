// Derived contact parameters and time-step rules (see material.hpp).
#include "material.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "errors.hpp"

namespace tapdem {

std::string format_value(double v) {
  std::ostringstream s;
  s.precision(9);
  s << v;
  return s.str();
}

namespace {
void require(bool ok, const std::string& key, double value, const std::string& rule) {
  if (!ok) throw InputError(key + " = " + format_value(value) + ": must be " + rule);
}
}  // namespace

void validate_material(const Material& m, const std::string& prefix) {
  require(std::isfinite(m.young) && m.young > 0, prefix + "young", m.young, "> 0 (Pa)");
  require(std::isfinite(m.poisson) && m.poisson > -1 && m.poisson < 0.5, prefix + "poisson",
          m.poisson, "in (-1, 0.5)");
  require(std::isfinite(m.restitution) && m.restitution > 0 && m.restitution <= 1,
          prefix + "restitution", m.restitution, "in (0, 1]");
  require(std::isfinite(m.friction) && m.friction >= 0, prefix + "friction", m.friction, ">= 0");
  require(std::isfinite(m.density) && m.density > 0, prefix + "density", m.density,
          "> 0 (kg/m^3)");
}

double effective_young(const Material& a, const Material& b) {
  return 1.0 / ((1 - a.poisson * a.poisson) / a.young + (1 - b.poisson * b.poisson) / b.young);
}

double effective_shear(const Material& a, const Material& b) {
  return 1.0 / (2 * (2 - a.poisson) * (1 + a.poisson) / a.young +
                2 * (2 - b.poisson) * (1 + b.poisson) / b.young);
}

double damping_beta(double e) {
  if (e >= 1) return 0;
  const double l = std::log(e);
  return l / std::sqrt(l * l + kPi * kPi);
}

PairParams pair_params(const Material& a, const Material& b, double restitution, double friction) {
  PairParams p;
  p.e_star = static_cast<real>(effective_young(a, b));
  p.g_star = static_cast<real>(effective_shear(a, b));
  p.damp = static_cast<real>(-2.0 * std::sqrt(5.0 / 6.0) * damping_beta(restitution));
  p.mu = static_cast<real>(friction);
  p.t_ratio = static_cast<real>(std::sqrt(4.0 * effective_shear(a, b) / effective_young(a, b)));
  return p;
}

double sphere_mass(double radius, double density) {
  return 4.0 / 3.0 * kPi * radius * radius * radius * density;
}

double rayleigh_time(double radius, const Material& m) {
  const double shear = m.young / (2 * (1 + m.poisson));
  return kPi * radius * std::sqrt(m.density / shear) / (0.1631 * m.poisson + 0.8766);
}

double hertz_max_overlap(double m_star, double r_star, double e_star, double v) {
  return std::pow(15.0 * m_star * v * v / (16.0 * e_star * std::sqrt(r_star)), 0.4);
}

double hertz_contact_time(double m_star, double r_star, double e_star, double v) {
  return 2.868 * std::pow(m_star * m_star / (r_star * e_star * e_star * v), 0.2);
}

double hertz_peak_force(double m_star, double r_star, double e_star, double v) {
  const double d = hertz_max_overlap(m_star, r_star, e_star, v);
  return 4.0 / 3.0 * e_star * std::sqrt(r_star) * d * std::sqrt(d);
}

TimeStep derive_time_step(double r_min, double r_max, const Material& grain, const Material& wall,
                          double v_max, const TimeStepRule& rule) {
  TimeStep ts;
  ts.v_max = v_max;
  ts.rayleigh = rayleigh_time(r_min, grain);
  // The shortest contact is the lightest, smallest pair at the highest speed; Hertz contacts get
  // shorter as v grows (t_c ~ v^-1/5), so v_max sets the bound.
  const double m = sphere_mass(r_min, grain.density);
  const double tc_gg =
      hertz_contact_time(m / 2, r_min / 2, effective_young(grain, grain), v_max);
  const double tc_gw = hertz_contact_time(m, r_min, effective_young(grain, wall), v_max);
  ts.contact_time = std::min(tc_gg, tc_gw);
  (void)r_max;
  const double beta = damping_beta(std::min(grain.restitution, wall.restitution));
  ts.damping_limit = beta == 0 ? INFINITY
                               : rule.restitution_error * ts.contact_time /
                                     (rule.damping_error_coefficient * beta * beta);
  ts.dt = std::min({rule.rayleigh_fraction_default * ts.rayleigh,
                    ts.contact_time / rule.steps_per_contact_default, ts.damping_limit});
  ts.bound = std::min(rule.rayleigh_fraction_bound * ts.rayleigh,
                      ts.contact_time / rule.steps_per_contact_bound);
  return ts;
}

void check_user_time_step(double dt, const TimeStep& ts, bool override_bound,
                          const std::string& key) {
  if (!(std::isfinite(dt) && dt > 0))
    throw InputError(key + " = " + format_value(dt) + ": must be > 0 (s)");
  if (dt > ts.bound && !override_bound)
    throw InputError(key + " = " + format_value(dt) + ": must be <= the stability bound " +
                     format_value(ts.bound) + " s (min of 0.2 Rayleigh time " +
                     format_value(ts.rayleigh) + " s and 1/20 of the Hertz contact time " +
                     format_value(ts.contact_time) + " s at " + format_value(ts.v_max) +
                     " m/s); pass the override to run anyway");
}

}  // namespace tapdem
