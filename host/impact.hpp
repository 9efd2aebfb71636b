// Binary impact driver: one sphere against the floor or against an equal sphere at rest, run with the
// engine's own kernels and time-step rules; used for calibration and by the validation tests.
#pragma once

#include <string>
#include <vector>

#include "host/material.hpp"

namespace tapdem {

struct ImpactSpec {
  std::string target = "wall";  // "wall" or "sphere"
  double diameter = 1e-3;       // m
  Material material;            // grain (and wall) material
  double speed = 0.5;           // impact speed (m/s)
  double angle_deg = 0;         // incidence angle from the surface normal (degrees)
  double spin = 0;              // initial spin about the axis normal to the plane of incidence (rad/s)
  bool liggghts_tangential = false;
  double dt = 0;                // 0: the engine's automatic step
  bool dt_override = false;
  bool record = false;          // keep the (t, overlap, normal force) curve
};

struct ImpactResult {
  double contact_duration = 0;  // s, from first to last overlap (interpolated to the zero crossings)
  double max_overlap = 0;       // m
  double peak_normal_force = 0; // N
  double restitution_normal = 0;      // -v_n' / v_n (relative normal velocity of the centres)
  double restitution_tangential = 0;  // v_t' / v_t (centre tangential velocity; NaN at normal incidence)
  double rebound_angle = 0;           // degrees from the normal, atan(v_t' / v_n')
  double rebound_spin = 0;            // rad/s, same axis and sign convention as the input spin
  double energy_before = 0, energy_after = 0;  // J, kinetic (translational + rotational), all bodies
  double dt = 0;
  long steps = 0;
  // With record: samples during contact.
  std::vector<double> t, overlap, normal_force;
};

// Throws InputError (naming the option, value and rule) on bad input.
ImpactResult run_impact(const ImpactSpec& spec);

// The JSON object `tapdem impact` prints.
std::string impact_json(const ImpactResult& r);

}  // namespace tapdem
