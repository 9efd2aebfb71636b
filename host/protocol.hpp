// Tapping protocols: the exact tap-by-tap schedule of a scene's legs (fixed, continuous, stepwise
// with optional reverse), its step counts computed without accumulating floating error, and cost.
#pragma once

#include <cstdint>
#include <vector>

#include "host/scene.hpp"

namespace tapdem {

struct TapSpec {
  int leg;          // index into Scene::protocol
  int step;         // step within the leg (continuous: the tap's index; reverse steps continue on)
  int tap_in_step;  // tap within the step
  double amplitude;  // m
  double gamma;      // A omega^2 / g
  bool discard;      // excluded from stationary averages (the first taps of a step)
  bool reverse = false;  // part of a stepwise leg's increasing branch
};

// No scene may schedule more taps than this (the paper's four protocols need 185,590).
inline constexpr std::int64_t kMaxScheduleTaps = 5'000'000;

// Ends and steps within this fraction of a step still count as reached, so that 0.004 - 199 x 2e-5
// lands on 2e-5 whichever way the last bit rounds.
inline constexpr double kStepTolerance = 1e-9;

// Steps of a leg's decreasing (or only) branch: a fixed leg is one step; a continuous leg has one
// step per tap. Returned as a double so absurd inputs can be refused before any integer overflows.
double leg_step_count(const Scene& s, const Leg& leg);
// The amplitude of step j of the leg's first branch, computed from integer counts of each step
// size (A_start - min(j,k) dA - max(0,j-k) dA2), never by repeated subtraction.
double step_amplitude(const Scene& s, const Leg& leg, std::int64_t j);
// Taps of the leg, both branches.
double leg_tap_count(const Scene& s, const Leg& leg);
double total_taps(const Scene& s);

struct LegSummary {
  std::int64_t steps = 0, taps = 0;  // both branches
  double a_first = 0, a_last = 0;    // m, first and last tap of the leg
  double a_min = 0, a_max = 0;       // m, over the leg
  double gamma_first = 0, gamma_last = 0;
};
LegSummary summarize_leg(const Scene& s, int leg);

std::vector<TapSpec> build_schedule(const Scene& s);

// Estimated cost of one realization. A tap lasts pi/omega + 2 A omega / g (the pile's flight after
// it leaves the floor at up to 2 A omega) + kSettleAllowance, never more than settle.max_time; the
// pour lasts sqrt(2 z_top / g) + kSettleAllowance, never more than pour.settle.max_time.
// The allowance is rough: demo.toml's 800-grain pile still moved at 0.13 s after taps at Gamma 2.7.
inline constexpr double kSettleAllowance = 0.07;  // s
struct CostEstimate {
  double pour_time = 0, tap_time = 0;  // simulated seconds per realization
  double steps = 0;                    // time steps per realization
  double particle_steps = 0;           // grains x steps, all realizations
};
CostEstimate estimate_cost(const Scene& s, double dt);

}  // namespace tapdem
