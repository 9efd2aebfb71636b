// Binary impact driver (see impact.hpp): builds a one- or two-grain System without gravity and
// follows the contact from first touch to separation.
#include "impact.hpp"

#include <cmath>
#include <sstream>

#include "host/errors.hpp"
#include "host/system.hpp"

namespace tapdem {

namespace {
void require(bool ok, const std::string& key, double v, const std::string& rule) {
  if (!ok) throw InputError(key + " = " + format_value(v) + ": must be " + rule);
}
}  // namespace

ImpactResult run_impact(const ImpactSpec& s) {
  require(std::isfinite(s.diameter) && s.diameter > 0, "--diameter", s.diameter, "> 0 (m)");
  require(std::isfinite(s.speed) && s.speed > 0, "--speed", s.speed, "> 0 (m/s)");
  require(std::isfinite(s.angle_deg) && s.angle_deg >= 0 && s.angle_deg < 90, "--angle",
          s.angle_deg, "in [0, 90) degrees from the normal");
  require(std::isfinite(s.spin), "--spin", s.spin, "finite (rad/s)");
  if (s.target != "wall" && s.target != "sphere")
    throw InputError("--target = " + s.target + ": must be 'wall' or 'sphere'");
  try {
    validate_material(s.material, "--");
  } catch (const InputError& e) {
    throw InputError(e.what());
  }

  const double r = 0.5 * s.diameter;
  const double th = s.angle_deg * kPi / 180.0;
  const double vn = s.speed * std::cos(th), vt = s.speed * std::sin(th);
  const bool wall = s.target == "wall";

  EngineConfig cfg;
  cfg.grain = s.material;
  cfg.wall = s.material;
  cfg.liggghts_tangential = s.liggghts_tangential;
  cfg.gravity = 0;
  cfg.side_wall = false;
  cfg.container_radius = 1.0;
  cfg.moving_walls = false;
  cfg.dt = s.dt;
  cfg.dt_override = s.dt_override;
  cfg.v_max = s.speed;
  cfg.skin = r;
  cfg.guard_every = 0;
  cfg.reorder_every = 0;
  // Start a small gap apart so the first step is contact-free; the gap is a fraction of the
  // largest overlap so the flight before contact is short.
  const double gap = 0.02 * r;
  GrainSet g;
  if (wall) {
    // The floor (z = 0) is the target; the grain comes down along -z, sliding along +x.
    g.x = {0};
    g.y = {0};
    g.z = {r + gap};
    g.vx = {vt};
    g.vy = {0};
    g.vz = {-vn};
    g.wx = {0};
    g.wy = {s.spin};
    g.wz = {0};
    g.radius = {r};
  } else {
    // The target sphere sits far above the floor; the projectile hits it from above.
    const double z0 = 50 * r;
    g.x = {0, 0};
    g.y = {0, 0};
    g.z = {z0 + 2 * r + gap, z0};
    g.vx = {vt, 0};
    g.vy = {0, 0};
    g.vz = {-vn, 0};
    g.wx = {0, 0};
    g.wy = {s.spin, 0};
    g.wz = {0, 0};
    g.radius = {r, r};
  }
  System sys(cfg, g);
  ImpactResult res;
  res.dt = sys.dt();
  const double m = sphere_mass(r, s.material.density), inertia = 0.4 * m * r * r;

  auto energy = [&]() {
    double kt, kr;
    sys.kinetic_energy(kt, kr);
    return kt + kr;
  };
  // Overlap and relative velocities from the host copy.
  auto overlap = [&]() {
    sys.sync_to_host();
    if (wall) return r - sys.z()[0];
    const double dz = sys.z()[0] - sys.z()[1], dx = sys.x()[0] - sys.x()[1];
    return 2 * r - std::sqrt(dx * dx + dz * dz);
  };
  res.energy_before = energy();
  const double t_c = hertz_contact_time(wall ? m : m / 2, wall ? r : r / 2,
                                        effective_young(s.material, s.material), s.speed);
  const long limit = static_cast<long>(20 * (t_c + gap / vn) / sys.dt()) + 1000;
  double prev = overlap(), t_prev = sys.time();
  bool touched = false;
  double t_start = 0, t_end = 0;
  long n = 0;
  for (; n < limit; ++n) {
    sys.step();
    const double d = overlap(), t = sys.time();
    if (d > 0) {
      if (!touched) {
        touched = true;
        t_start = t_prev + (t - t_prev) * (0 - prev) / (d - prev);  // linear zero crossing
      }
      res.max_overlap = std::max(res.max_overlap, d);
      // The kernel's normal force on grain 0 (contact force along the normal, no gravity).
      double fn;
      if (wall) {
        fn = sys.fz()[0];
      } else {
        const double dz = sys.z()[0] - sys.z()[1], dx = sys.x()[0] - sys.x()[1];
        const double L = std::sqrt(dx * dx + dz * dz);
        fn = (sys.fx()[0] * dx + sys.fz()[0] * dz) / L;
      }
      res.peak_normal_force = std::max(res.peak_normal_force, fn);
      if (s.record) {
        res.t.push_back(t);
        res.overlap.push_back(d);
        res.normal_force.push_back(fn);
      }
    } else if (touched) {
      t_end = t_prev + (t - t_prev) * (0 - prev) / (d - prev);
      break;
    }
    prev = d;
    t_prev = t;
  }
  if (!touched || t_end == 0)
    throw RuntimeFailure("impact: the contact did not end within " + std::to_string(limit) +
                         " steps");
  // A few more steps so that no force acts any more (the contact has opened).
  sys.step();
  sys.sync_to_host();
  res.steps = n + 1;
  res.contact_duration = t_end - t_start;
  res.energy_after = energy();
  double vn_after, vt_after, w_after;
  if (wall) {
    vn_after = sys.vz()[0];
    vt_after = sys.vx()[0];
    w_after = sys.wy()[0];
  } else {
    // Relative velocity of projectile w.r.t. target along the initial line of centres (z) and x.
    vn_after = sys.vz()[0] - sys.vz()[1];
    vt_after = sys.vx()[0] - sys.vx()[1];
    w_after = sys.wy()[0];
  }
  res.restitution_normal = vn_after / vn;
  res.restitution_tangential = vt != 0 ? vt_after / vt : NAN;
  res.rebound_angle = std::atan2(vt_after, vn_after) * 180.0 / kPi;
  res.rebound_spin = w_after;
  (void)inertia;
  return res;
}

std::string impact_json(const ImpactResult& r) {
  std::ostringstream o;
  o.precision(10);
  auto num = [&](double v) {
    if (std::isfinite(v)) o << v;
    else o << "null";
  };
  o << "{\"contact_duration\": ";
  num(r.contact_duration);
  o << ", \"max_overlap\": ";
  num(r.max_overlap);
  o << ", \"peak_normal_force\": ";
  num(r.peak_normal_force);
  o << ", \"restitution_normal\": ";
  num(r.restitution_normal);
  o << ", \"restitution_tangential\": ";
  num(r.restitution_tangential);
  o << ", \"rebound_angle\": ";
  num(r.rebound_angle);
  o << ", \"rebound_spin\": ";
  num(r.rebound_spin);
  o << ", \"energy_before\": ";
  num(r.energy_before);
  o << ", \"energy_after\": ";
  num(r.energy_after);
  o << ", \"dt\": ";
  num(r.dt);
  o << ", \"steps\": " << r.steps << "}";
  return o.str();
}

}  // namespace tapdem
