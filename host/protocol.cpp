// Builds tap schedules from a scene's protocol legs (rules in docs/scenes.md, "Protocol rules").
#include "host/protocol.hpp"

#include <algorithm>
#include <cmath>

namespace tapdem {

namespace {

struct Resolved {
  double a0 = 0, a1 = 0, d1 = 0, d2 = 0;
};

Resolved resolve(const Scene& s, const Leg& leg) {
  Resolved r;
  r.a0 = leg.start.amplitude(s.omega, s.gravity);
  r.a1 = leg.end.amplitude(s.omega, s.gravity);
  r.d1 = leg.delta.amplitude(s.omega, s.gravity);
  r.d2 = leg.delta_steps >= 0 ? leg.delta_2.amplitude(s.omega, s.gravity) : r.d1;
  return r;
}

// Whole steps of size d that fit into span, counting one that falls short by kStepTolerance of a
// step as fitting.
double whole_steps(double span, double d) { return std::floor(span / d + kStepTolerance); }

}  // namespace

double leg_step_count(const Scene& s, const Leg& leg) {
  switch (leg.kind) {
    case LegKind::fixed:
      return 1;
    case LegKind::continuous: {
      const Resolved r = resolve(s, leg);
      if (r.a0 == r.a1) return 1;
      return whole_steps(std::fabs(r.a1 - r.a0), r.d1) + 1;
    }
    case LegKind::stepwise: {
      const Resolved r = resolve(s, leg);
      if (leg.delta_steps < 0) return whole_steps(r.a0 - r.a1, r.d1) + 1;
      const double k = leg.delta_steps;
      const double ak = r.a0 - k * r.d1;
      // The coarse decrements overshoot the end: only the steps they reach above it count.
      if (ak < r.a1 - kStepTolerance * r.d1) return whole_steps(r.a0 - r.a1, r.d1) + 1;
      return k + 1 + std::max(0.0, whole_steps(ak - r.a1, r.d2));
    }
  }
  return 0;
}

double step_amplitude(const Scene& s, const Leg& leg, std::int64_t j) {
  if (leg.kind == LegKind::fixed) return leg.amplitude.amplitude(s.omega, s.gravity);
  const Resolved r = resolve(s, leg);
  const double jd = static_cast<double>(j);
  if (leg.kind == LegKind::continuous) return r.a1 >= r.a0 ? r.a0 + jd * r.d1 : r.a0 - jd * r.d1;
  if (leg.delta_steps < 0 || j <= leg.delta_steps) return r.a0 - jd * r.d1;
  const double k = leg.delta_steps;
  return r.a0 - k * r.d1 - (jd - k) * r.d2;
}

double leg_tap_count(const Scene& s, const Leg& leg) {
  switch (leg.kind) {
    case LegKind::fixed:
      return leg.taps;
    case LegKind::continuous:
      return leg_step_count(s, leg);
    case LegKind::stepwise:
      return leg_step_count(s, leg) * leg.taps_per_step * (leg.reverse ? 2 : 1);
  }
  return 0;
}

double total_taps(const Scene& s) {
  double n = 0;
  for (const Leg& leg : s.protocol) n += leg_tap_count(s, leg);
  return n;
}

LegSummary summarize_leg(const Scene& s, int index) {
  const Leg& leg = s.protocol.at(static_cast<std::size_t>(index));
  LegSummary m;
  const auto first_branch = static_cast<std::int64_t>(leg_step_count(s, leg));
  m.steps = first_branch * (leg.kind == LegKind::stepwise && leg.reverse ? 2 : 1);
  m.taps = static_cast<std::int64_t>(leg_tap_count(s, leg));
  m.a_first = step_amplitude(s, leg, 0);
  const double a_end = step_amplitude(s, leg, first_branch - 1);
  m.a_last = leg.kind == LegKind::stepwise && leg.reverse ? m.a_first : a_end;
  m.a_min = std::min(m.a_first, a_end);
  m.a_max = std::max(m.a_first, a_end);
  const double to_gamma = s.omega * s.omega / s.gravity;
  m.gamma_first = m.a_first * to_gamma;
  m.gamma_last = m.a_last * to_gamma;
  return m;
}

std::vector<TapSpec> build_schedule(const Scene& s) {
  std::vector<TapSpec> out;
  out.reserve(static_cast<std::size_t>(std::min<double>(total_taps(s), kMaxScheduleTaps)));
  const double to_gamma = s.omega * s.omega / s.gravity;
  for (std::size_t li = 0; li < s.protocol.size(); ++li) {
    const Leg& leg = s.protocol[li];
    const int l = static_cast<int>(li);
    const auto steps = static_cast<std::int64_t>(leg_step_count(s, leg));
    switch (leg.kind) {
      case LegKind::fixed: {
        const double a = step_amplitude(s, leg, 0);
        for (int t = 0; t < leg.taps; ++t) out.push_back({l, 0, t, a, a * to_gamma, t < leg.discard});
        break;
      }
      case LegKind::continuous:
        for (std::int64_t j = 0; j < steps; ++j) {
          const double a = step_amplitude(s, leg, j);
          out.push_back({l, static_cast<int>(j), 0, a, a * to_gamma, false});
        }
        break;
      case LegKind::stepwise: {
        const std::int64_t branches = leg.reverse ? 2 : 1;
        for (std::int64_t j = 0; j < branches * steps; ++j) {
          const bool up = j >= steps;
          // The increasing branch mirrors the decreasing one, lowest step first.
          const double a = step_amplitude(s, leg, up ? 2 * steps - 1 - j : j);
          for (int t = 0; t < leg.taps_per_step; ++t)
            out.push_back({l, static_cast<int>(j), t, a, a * to_gamma, t < leg.discard, up});
        }
        break;
      }
    }
  }
  return out;
}

CostEstimate estimate_cost(const Scene& s, double dt) {
  CostEstimate c;
  const double half = kPi / s.omega;
  const auto tap_time = [&](double a) {
    return std::min(s.settle.max_time, half + 2 * a * s.omega / s.gravity + kSettleAllowance);
  };
  int pours = 1;
  for (std::size_t li = 0; li < s.protocol.size(); ++li) {
    const Leg& leg = s.protocol[li];
    if (li > 0 && leg.fresh) ++pours;
    const auto steps = static_cast<std::int64_t>(leg_step_count(s, leg));
    double per_branch = 0;
    if (leg.kind == LegKind::fixed) {
      per_branch = leg.taps * tap_time(step_amplitude(s, leg, 0));
    } else {
      const int taps = leg.kind == LegKind::stepwise ? leg.taps_per_step : 1;
      for (std::int64_t j = 0; j < steps; ++j) per_branch += taps * tap_time(step_amplitude(s, leg, j));
    }
    c.tap_time += per_branch * (leg.kind == LegKind::stepwise && leg.reverse ? 2 : 1);
  }
  c.pour_time = pours * std::min(s.pour_settle.max_time,
                                 std::sqrt(2 * pour_z_top(s) / s.gravity) + kSettleAllowance);
  c.steps = (c.pour_time + c.tap_time) / dt;
  c.particle_steps = static_cast<double>(s.count) * c.steps * s.realizations;
  return c;
}

}  // namespace tapdem
