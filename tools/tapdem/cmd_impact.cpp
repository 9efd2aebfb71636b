// `tapdem impact`: one binary collision with the engine's kernels, printed as one JSON object.
#include <iostream>
#include <memory>

#include "host/impact.hpp"
#include "tools/tapdem/commands.hpp"

namespace {
tapdem::cli::Registration reg(
    "impact", "Run one sphere against the floor or an equal sphere at rest; print JSON", 10,
    [](CLI::App& sub) {
      auto s = std::make_shared<tapdem::ImpactSpec>();
      sub.add_option("--target", s->target, "wall or sphere")->capture_default_str();
      sub.add_option("--diameter", s->diameter, "grain diameter (m)")->capture_default_str();
      sub.add_option("--density", s->material.density, "density (kg/m^3)")->capture_default_str();
      sub.add_option("--young", s->material.young, "Young's modulus (Pa)")->capture_default_str();
      sub.add_option("--poisson", s->material.poisson, "Poisson ratio")->capture_default_str();
      sub.add_option("--restitution", s->material.restitution, "coefficient of restitution")
          ->capture_default_str();
      sub.add_option("--friction", s->material.friction, "friction coefficient")
          ->capture_default_str();
      sub.add_option("--speed", s->speed, "impact speed (m/s)")->capture_default_str();
      sub.add_option("--angle", s->angle_deg, "incidence angle from the normal (degrees)")
          ->capture_default_str();
      sub.add_option("--spin", s->spin,
                     "initial spin about the axis normal to the plane of incidence (rad/s)")
          ->capture_default_str();
      sub.add_option("--dt", s->dt, "time step (s); 0 = automatic")->capture_default_str();
      sub.add_flag("--dt-override", s->dt_override, "accept a time step above the stability bound");
      sub.add_flag("--liggghts-tangential", s->liggghts_tangential,
                   "Coulomb limit on the tangential spring only, as LIGGGHTS 3.8");
      return std::function<int()>([s] {
        std::cout << tapdem::impact_json(tapdem::run_impact(*s)) << std::endl;
        return 0;
      });
    });
}  // namespace
