// Binary impacts against Hertz theory and rigid-body impulse theory (Chung & Ooi 2011 tests 1-5),
// through `run_impact`, the code path of `tapdem impact`.
#include <gtest/gtest.h>

#include <cmath>
#include <iostream>

#include "host/errors.hpp"
#include "host/impact.hpp"
#include "kernels/config.hpp"

namespace tapdem {
namespace {

Material paper_material(double e = 0.5, double mu = 0.5) {
  Material m;
  m.young = 1e8;
  m.poisson = 0.3;
  m.restitution = e;
  m.friction = mu;
  m.density = 2500;
  return m;
}

ImpactSpec spec(const std::string& target, double v, double e, double mu = 0, double angle = 0) {
  ImpactSpec s;
  s.target = target;
  s.diameter = 1e-3;
  s.material = paper_material(e, mu);
  s.speed = v;
  s.angle_deg = angle;
  return s;
}

void report(const std::string& what, double expected, double measured, double tol_rel) {
  std::cout << "[impact] " << what << ": expected " << expected << ", measured " << measured
            << ", rel. error " << (measured / expected - 1) << " (tolerance " << tol_rel << ")\n";
  EXPECT_NEAR(measured / expected, 1.0, tol_rel) << what;
}

TEST(Impact, HertzForceOverlapCurve) {
  for (const char* target : {"wall", "sphere"}) {
    ImpactSpec s = spec(target, 0.5, 1.0);
    s.record = true;
    const ImpactResult r = run_impact(s);
    const bool wall = std::string(target) == "wall";
    const double e_star = effective_young(s.material, s.material);
    const double r_star = wall ? 0.5e-3 : 0.25e-3;
    double worst = 0;
    for (std::size_t k = 0; k < r.overlap.size(); ++k) {
      const double d = r.overlap[k];
      const double hertz = 4.0 / 3.0 * e_star * std::sqrt(r_star) * d * std::sqrt(d);
      worst = std::max(worst, std::fabs(r.normal_force[k] - hertz) / hertz);
    }
    // The overlap is a difference of positions a thousand times larger than it: with float
    // storage the recorded force and overlap disagree by 6-8e-4 (measured), hence 2e-3 there.
    const double tol = sizeof(real) == 8 ? 1e-9 : 2e-3;
    std::cout << "[impact] " << target << " F(delta) vs 4/3 E* sqrt(R*) delta^1.5 over "
              << r.overlap.size() << " samples: max rel. deviation " << worst
              << " (tolerance " << tol << ")\n";
    EXPECT_GT(r.overlap.size(), 30u);
    EXPECT_LT(worst, tol);
  }
}

TEST(Impact, ElasticDurationOverlapPeakForceMatchHertz) {
  for (const char* target : {"wall", "sphere"})
    for (double v : {0.1, 1.0, 10.0}) {
      ImpactSpec s = spec(target, v, 1.0);
      const ImpactResult r = run_impact(s);
      const bool wall = std::string(target) == "wall";
      const double m = sphere_mass(0.5e-3, 2500);
      const double m_star = wall ? m : m / 2, r_star = wall ? 0.5e-3 : 0.25e-3;
      const double e_star = effective_young(s.material, s.material);
      const std::string tag = std::string(target) + " v=" + std::to_string(v);
      report(tag + " contact duration", hertz_contact_time(m_star, r_star, e_star, v),
             r.contact_duration, 0.01);
      report(tag + " max overlap", hertz_max_overlap(m_star, r_star, e_star, v), r.max_overlap,
             0.01);
      report(tag + " peak force", hertz_peak_force(m_star, r_star, e_star, v),
             r.peak_normal_force, 0.01);
    }
}

TEST(Impact, PhysicsReferenceNumbers) {
  // Values worked out in shared/physics-reference.md (grain-wall, v = 0.5 m/s; grain-grain, 1 m/s).
  const ImpactResult w = run_impact(spec("wall", 0.5, 1.0));
  report("paper grain-wall 0.5 m/s t_c", 5.3554e-05, w.contact_duration, 0.01);
  report("paper grain-wall 0.5 m/s delta_max", 9.0986e-06, w.max_overlap, 0.01);
  report("paper grain-wall 0.5 m/s F_max", 4.4959e-02, w.peak_normal_force, 0.01);
  const ImpactResult g = run_impact(spec("sphere", 1.0, 1.0));
  report("paper grain-grain 1 m/s t_c", 4.0587e-05, g.contact_duration, 0.01);
  report("paper grain-grain 1 m/s delta_max", 1.3791e-05, g.max_overlap, 0.01);
}

// With float storage (the mixed and float builds) the most damped case, two spheres at e = 0.1,
// rebounds 1.6 % fast (0.6 % slow in double): 2 % there; docs/accuracy.md's float rows use e = 0.5.
TEST(Impact, RestitutionMatchesInput) {
  for (const char* target : {"wall", "sphere"})
    for (double e : {0.1, 0.5, 0.9}) {
      const ImpactResult r = run_impact(spec(target, 0.5, e));
      const double tol = sizeof(real) == 4 && e < 0.2 ? 0.02 : 0.01;
      report(std::string(target) + " restitution e=" + std::to_string(e), e,
             r.restitution_normal, tol);
      EXPECT_LT(r.energy_after, r.energy_before);
    }
}

// Rigid-body impulse theory for an oblique impact on a wall that slides throughout the contact:
// tangential impulse mu (1+e) m v_n, so v_t' = v_t - mu (1+e) v_n and w' r = 5/2 mu (1+e) v_n
// (spin about +y; the contact point slips at v_t - r w). It slides throughout when
// tan(theta) > 7/2 mu (1+e), above 69 degrees here. The compliant contact sticks briefly while the
// spring loads and the damped normal force turns tensile at the end: the rebound spin, which
// measures the tangential impulse itself, deviates by up to 3.1 % (at 80 degrees), hence 4 % there.
TEST(Impact, ObliqueSlidingRegimeMatchesImpulseTheory) {
  const double mu = 0.5, e = 0.5, v = 1.0;
  for (double angle : {75.0, 80.0, 85.0}) {
    ImpactSpec s = spec("wall", v, e, mu, angle);
    const ImpactResult r = run_impact(s);
    const double th = angle * kPi / 180, vn = v * std::cos(th), vt = v * std::sin(th);
    const double en = r.restitution_normal;  // use the measured e_n so only friction is tested
    const double vt_after = vt - mu * (1 + en) * vn;
    report("sliding " + std::to_string(angle) + " deg tangential restitution", vt_after / vt,
           r.restitution_tangential, 0.03);
    report("sliding " + std::to_string(angle) + " deg rebound spin",
           2.5 * mu * (1 + en) * vn / 0.5e-3, r.rebound_spin, 0.04);
    report("sliding " + std::to_string(angle) + " deg rebound angle",
           std::atan2(vt_after, en * vn) * 180 / kPi, r.rebound_angle, 0.03);
  }
}

// In every regime the angular momentum about the contact point is conserved during a wall
// impact (the normal force passes through it, friction acts at it): v_t + 2/5 r w = const.
TEST(Impact, ObliqueAngularMomentumAboutContactPoint) {
  const double r0 = 0.5e-3;
  for (double spin : {0.0, -300.0, 300.0})
    for (double angle : {5.0, 15.0, 30.0, 45.0, 70.0}) {
      ImpactSpec s = spec("wall", 1.0, 0.5, 0.5, angle);
      s.spin = spin;
      const ImpactResult r = run_impact(s);
      const double vt = std::sin(angle * kPi / 180);
      // Spin about +y: d(v_t) = F_t dt/m and d(w) = -r F_t dt/I cancel in v_t + 2/5 r w.
      const double before = vt + 0.4 * r0 * spin;
      const double after = r.restitution_tangential * vt + 0.4 * r0 * r.rebound_spin;
      const double err = std::fabs(after - before) / std::max(std::fabs(before), 0.05);
      std::cout << "[impact] L_contact angle " << angle << " spin " << spin << ": before "
                << before << " after " << after << " rel " << err << " (tolerance 0.01)\n";
      EXPECT_LT(err, 0.01);
      EXPECT_LE(r.energy_after, r.energy_before * (1 + 1e-9));
    }
}

TEST(Impact, ObliqueStickingRegimeRollsNearFiveSevenths) {
  // Below the critical angle tan(theta) < 7/2 mu (1+e) the contact stops slipping; rigid theory
  // gives rolling, v_t' = 5/7 v_t. The Mindlin spring adds a tangential rebound, so this checks
  // the regime, not an exact number: e_t well above the sliding prediction and near 5/7.
  const double mu = 0.5, e = 0.5, v = 1.0, angle = 10.0;
  const ImpactResult r = run_impact(spec("wall", v, e, mu, angle));
  const double th = angle * kPi / 180;
  const double sliding = 1 - mu * (1 + r.restitution_normal) / std::tan(th);
  std::cout << "[impact] sticking 10 deg: e_t = " << r.restitution_tangential
            << ", sliding theory would give " << sliding << ", rolling 5/7 = " << 5.0 / 7
            << " (accepted band 5/7 +- 0.15)\n";
  EXPECT_NEAR(r.restitution_tangential, 5.0 / 7, 0.15);
  EXPECT_GT(r.restitution_tangential, sliding + 0.5);
}

TEST(Impact, LiggghtsModeDampsUncappedWhileSticking) {
  // LIGGGHTS 3.8 drops the tangential damping while a contact slides but adds it, uncapped, while
  // it sticks (the first and last moments of an oblique impact), so its effective friction
  // (tangential / normal impulse) exceeds mu; the capped mode stays at mu. Measured: print it.
  const double mu = 0.5, angle = 75.0;
  ImpactSpec a = spec("wall", 1.0, 0.5, mu, angle), b = a;
  b.liggghts_tangential = true;
  const ImpactResult ra = run_impact(a), rb = run_impact(b);
  const double th = angle * kPi / 180, vn = std::cos(th), vt = std::sin(th);
  const double mu_eff_a = vt * (1 - ra.restitution_tangential) / ((1 + ra.restitution_normal) * vn);
  const double mu_eff_b = vt * (1 - rb.restitution_tangential) / ((1 + rb.restitution_normal) * vn);
  std::cout << "[impact] effective friction at 75 deg: capped " << mu_eff_a << ", LIGGGHTS mode "
            << mu_eff_b << " (mu = 0.5; capped within 2 %, LIGGGHTS above 1.05 mu)\n";
  EXPECT_NEAR(mu_eff_a / mu, 1.0, 0.02);
  EXPECT_GT(mu_eff_b, 1.05 * mu);
}

TEST(Impact, StiffAndFastCasesStayAccurate) {
  ImpactSpec stiff = spec("wall", 0.5, 0.5);
  stiff.material.young = 1e10;
  const ImpactResult a = run_impact(stiff);
  report("Y=1e10 restitution", 0.5, a.restitution_normal, 0.01);
  const ImpactResult b = run_impact(spec("wall", 10.0, 0.5));
  report("10 m/s restitution", 0.5, b.restitution_normal, 0.01);
  std::cout << "[impact] 10 m/s max overlap / radius = " << b.max_overlap / 0.5e-3 << "\n";
}

TEST(Impact, TimeStepAboveBoundIsRefused) {
  ImpactSpec s = spec("wall", 0.5, 0.5);
  s.dt = 1e-4;
  try {
    run_impact(s);
    FAIL() << "a time step above the bound was accepted";
  } catch (const InputError& e) {
    const std::string msg = e.what();
    std::cout << "[impact] refusal: " << msg << "\n";
    EXPECT_NE(msg.find("engine.dt = 0.0001"), std::string::npos);
    EXPECT_NE(msg.find("stability bound"), std::string::npos);
  }
  s.dt_override = true;  // the explicit override runs (badly) instead
  EXPECT_NO_THROW(run_impact(s));
}

TEST(Impact, BadInputNamesOption) {
  ImpactSpec s = spec("wall", -1, 0.5);
  try {
    run_impact(s);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("--speed = -1"), std::string::npos) << e.what();
  }
  s = spec("wall", 1, 1.5);
  try {
    run_impact(s);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("--restitution = 1.5: must be in (0, 1]"), std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace tapdem
