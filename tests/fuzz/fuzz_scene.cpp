// libFuzzer target: arbitrary bytes into parse_scene. InputError is the expected answer to bad input;
// anything else escaping, a sanitizer report, or an effective scene that does not read back is a bug.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>
#include <vector>

#include "host/errors.hpp"
#include "host/protocol.hpp"
#include "host/scene.hpp"

namespace {

[[noreturn]] void bug(const char* what, const std::string& detail) {
  std::fprintf(stderr, "fuzz_scene: %s\n%s\n", what, detail.c_str());
  std::abort();
}

// Lines "#set KEY=VALUE" are TOML comments, so the document stays what it is, and they also become
// overrides: the fuzzer reaches the --set path with the same input.
std::vector<std::string> overrides_in(std::string_view text) {
  std::vector<std::string> out;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    const std::string_view line = text.substr(pos, end - pos);
    if (line.substr(0, 5) == "#set ") out.emplace_back(line.substr(5));
    pos = end + 1;
  }
  return out;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace tapdem;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  Scene s;
  try {
    s = parse_scene(text, "fuzz.toml", overrides_in(text));
  } catch (const InputError&) {
    return 0;
  }
  const std::string eff = effective_scene_toml(s);
  Scene back;
  try {
    back = parse_scene(eff, "effective.toml", {});
  } catch (const InputError& e) {
    bug("the effective scene does not parse", std::string(e.what()) + "\n" + eff);
  }
  if (!(back == s)) bug("the effective scene reads back different", eff);
  if (effective_scene_toml(back) != eff) bug("the effective scene is not a fixed point", eff);

  const EngineConfig cfg = engine_config(s);
  if (!(std::isfinite(cfg.v_max) && cfg.v_max >= 0.1)) bug("v_max out of range", eff);
  if (s.count <= 20000) {
    const std::vector<double> d = draw_diameters(s, s.seed);
    if (d.size() != static_cast<std::size_t>(s.count)) bug("draw_diameters miscounts", eff);
  }
  if (total_taps(s) <= 20000) {
    const std::vector<TapSpec> taps = build_schedule(s);
    if (static_cast<double>(taps.size()) != total_taps(s)) bug("schedule size differs from total_taps", eff);
    for (const TapSpec& t : taps)
      if (!(t.amplitude > 0 && std::isfinite(t.gamma))) bug("a scheduled amplitude is not > 0", eff);
  }
  const TimeStep ts = derive_time_step(min_diameter(s) / 2, max_diameter(s) / 2, s.grain, s.wall, cfg.v_max);
  const CostEstimate c = estimate_cost(s, s.dt > 0 ? s.dt : ts.dt);
  if (!(c.particle_steps >= 0)) bug("cost estimate is not a number", eff);
  return 0;
}
