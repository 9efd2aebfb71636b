// Material constants, the effective Hertz-Mindlin pair parameters derived from them, and the
// time-step rules (Rayleigh time, Hertz contact duration) that keep the integration stable.
#pragma once

#include <string>

#include "kernels/hertz.hpp"

namespace tapdem {

struct Material {
  double young = 1e8;        // Y (Pa)
  double poisson = 0.3;      // nu
  double restitution = 0.5;  // e, 0 < e <= 1
  double friction = 0.5;     // mu >= 0
  double density = 2500;     // rho (kg/m^3)
  bool operator==(const Material&) const = default;
};

inline constexpr double kPi = 3.14159265358979323846;

// Throws InputError naming the key, the value and the rule when a constant is out of range.
void validate_material(const Material& m, const std::string& prefix);

double effective_young(const Material& a, const Material& b);  // E*
double effective_shear(const Material& a, const Material& b);  // G*
double damping_beta(double restitution);                        // beta = ln e / sqrt(ln^2 e + pi^2)
// Pair parameters; restitution and friction of a grain-wall pair are the wall's.
PairParams pair_params(const Material& a, const Material& b, double restitution, double friction);

double sphere_mass(double radius, double density);
double rayleigh_time(double radius, const Material& m);

// Elastic Hertz impact at relative speed v (Johnson 1985, ch. 11).
double hertz_contact_time(double m_star, double r_star, double e_star, double v);
double hertz_max_overlap(double m_star, double r_star, double e_star, double v);
double hertz_peak_force(double m_star, double r_star, double e_star, double v);

struct TimeStepRule {
  double rayleigh_fraction_default = 0.1, rayleigh_fraction_bound = 0.2;
  double steps_per_contact_default = 40, steps_per_contact_bound = 20;
  // Velocity Verlet evaluates the damping force with the half-step velocity, so the restitution
  // it produces is low by about k beta^2 dt/t_c (measured k = 8..11 for e = 0.1..0.9, see
  // docs/physics.md); the default step keeps that error below `restitution_error`.
  double restitution_error = 0.01, damping_error_coefficient = 12;
};

struct TimeStep {
  double dt = 0;            // chosen step
  double bound = 0;         // largest step accepted without an override
  double rayleigh = 0;      // Rayleigh time of the smallest grain
  double contact_time = 0;  // shortest Hertz contact (grain-grain or grain-wall) at v_max
  double damping_limit = 0; // largest step meeting the restitution-error target (inf if e = 1)
  double v_max = 0;         // impact speed the bound is built for
};

// The default step and its bound for grains of radii [r_min, r_max] hitting at up to v_max.
TimeStep derive_time_step(double r_min, double r_max, const Material& grain, const Material& wall,
                          double v_max, const TimeStepRule& rule = {});

// A user-chosen step above the bound is refused unless `override_bound`.
void check_user_time_step(double dt, const TimeStep& ts, bool override_bound, const std::string& key);

}  // namespace tapdem
