// Scene loading: the three shipped scenes, exact round trips of the effective scene, --set
// overrides, and a bad-input suite whose messages must name file, line, key, value and rule.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "host/errors.hpp"
#include "host/protocol.hpp"
#include "host/scene.hpp"

namespace tapdem {
namespace {

const std::string kScenes = std::string(TAPDEM_SOURCE_DIR) + "/scenes/";

// Line numbers matter: the bad-input tests below refer to them.
const std::string kMinimal =
    "[container]\n"                // 1
    "diameter = 0.01\n"            // 2
    "height = 0.05\n"              // 3
    "[grains]\n"                   // 4
    "count = 100\n"                // 5
    "diameters = [0.001]\n"        // 6
    "[tap]\n"                      // 7
    "omega = 100.0\n"              // 8
    "[[protocol.leg]]\n"           // 9
    "kind = \"fixed\"\n"           // 10
    "taps = 3\n"                   // 11
    "amplitude = 0.001\n";         // 12

// kMinimal with one line replaced (1-based), or with text appended when line == 0.
std::string edit(int line, const std::string& text) {
  if (line == 0) return kMinimal + text;
  std::string out;
  std::size_t pos = 0;
  for (int i = 1; pos < kMinimal.size(); ++i) {
    const std::size_t end = kMinimal.find('\n', pos);
    out += (i == line ? text : kMinimal.substr(pos, end - pos)) + "\n";
    pos = end + 1;
  }
  return out;
}

std::string error_of(const std::string& text, const std::vector<std::string>& overrides = {}) {
  try {
    parse_scene(text, "bad.toml", overrides);
  } catch (const InputError& e) {
    return e.what();
  }
  return "<no error>";
}

void expect_error(const std::string& text, const std::vector<std::string>& parts,
                  const std::vector<std::string>& overrides = {}) {
  const std::string msg = error_of(text, overrides);
  std::printf("  message: %s\n", msg.c_str());
  for (const auto& p : parts) EXPECT_NE(msg.find(p), std::string::npos) << "missing '" << p << "' in: " << msg;
}

TEST(Scene, MinimalSceneGetsDocumentedDefaults) {
  const Scene s = parse_scene(kMinimal, "dir/minimal.toml", {});
  EXPECT_EQ(s.name, "minimal");
  EXPECT_EQ(s.source, "dir/minimal.toml");
  EXPECT_EQ(s.count, 100);
  ASSERT_EQ(s.fractions.size(), 1u);
  EXPECT_EQ(s.fractions[0], 1.0);
  EXPECT_EQ(s.wall, s.grain);  // walls default to the grains' material
  EXPECT_EQ(s.settle.kind, SettleKind::per_grain);
  EXPECT_EQ(s.settle.unit, EnergyUnit::mgd);
  EXPECT_DOUBLE_EQ(s.pour_z_min, 0.001);  // one largest diameter
  EXPECT_EQ(s.trace_interval, 1e-4);
  ASSERT_EQ(s.protocol.size(), 1u);
  EXPECT_TRUE(s.protocol[0].fresh);
  EXPECT_EQ(s.protocol[0].name, "leg0");
}

TEST(Scene, PaperSceneHasThePapersNumbers) {
  const Scene s = load_scene(kScenes + "paper.toml", {});
  EXPECT_EQ(s.count, 60000);
  EXPECT_EQ(s.container_diameter, 0.024);
  EXPECT_EQ(s.container_height, 0.6);
  EXPECT_EQ(s.diameters, (std::vector<double>{0.001, 0.00102}));
  EXPECT_EQ(s.fractions, (std::vector<double>{0.5, 0.5}));
  for (const Material* m : {&s.grain, &s.wall}) {
    EXPECT_EQ(m->young, 1e8);
    EXPECT_EQ(m->poisson, 0.3);
    EXPECT_EQ(m->restitution, 0.5);
    EXPECT_EQ(m->friction, 0.5);
    EXPECT_EQ(m->density, 2500);
  }
  EXPECT_NEAR(s.omega, 133.684794, 1e-6);
  EXPECT_EQ(s.layers, 15);
  EXPECT_EQ(s.layer_z_min, 0.006875);
  EXPECT_EQ(s.layer_z_max, 0.11);
  EXPECT_EQ(s.wall_band, 0.002);
  EXPECT_EQ(s.realizations, 16);
  ASSERT_EQ(s.protocol.size(), 4u);
  for (const Leg& l : s.protocol) EXPECT_TRUE(l.fresh);
  EXPECT_EQ(s.protocol[3].kind, LegKind::stepwise);
  EXPECT_TRUE(s.protocol[3].reverse);
  // physics-reference.md: m g d of the number-weighted mean grain; the ~12 cm pile.
  std::printf("  mgd = %.6e J (ref 1.336660e-08), pile height %.4f m\n", mgd(s), expected_pile_height(s));
  EXPECT_NEAR(mgd(s), 1.336660e-08, 1e-13);
  EXPECT_NEAR(expected_pile_height(s), 0.119, 0.001);
  EXPECT_TRUE(scene_warnings(s).empty());
}

TEST(Scene, DemoAndCiScenesAreSmall) {
  const Scene demo = load_scene(kScenes + "demo.toml", {});
  EXPECT_GE(demo.count, 800);
  EXPECT_LE(demo.count, 1500);
  EXPECT_EQ(demo.protocol.at(0).kind, LegKind::stepwise);
  EXPECT_GT(demo.layers, 0);
  EXPECT_TRUE(scene_warnings(demo).empty());
  const Scene ci = load_scene(kScenes + "ci.toml", {});
  EXPECT_GE(ci.count, 150);
  EXPECT_LE(ci.count, 300);
  EXPECT_GE(total_taps(ci), 3);
  EXPECT_LE(total_taps(ci), 4);
  EXPECT_TRUE(scene_warnings(ci).empty());
  // The demo must finish in a few minutes: at 3e6 particle-steps/s, under 6 minutes.
  const EngineConfig cfg = engine_config(demo);
  const TimeStep ts = derive_time_step(min_diameter(demo) / 2, max_diameter(demo) / 2, demo.grain,
                                       demo.wall, cfg.v_max);
  const double ps = estimate_cost(demo, ts.dt).particle_steps;
  std::printf("  demo: %.3e particle-steps, %.0f s at 3e6/s\n", ps, ps / 3e6);
  EXPECT_LT(ps / 3e6, 360);
}

TEST(Scene, EffectiveTomlRoundTripsExactly) {
  for (const char* f : {"paper.toml", "demo.toml", "ci.toml"}) {
    const Scene s = load_scene(kScenes + f, {"run.seed=12345", "scene.description=\"a \\\"quoted\\\" \\t note\""});
    const std::string text = effective_scene_toml(s);
    const Scene back = parse_scene(text, "effective.toml", {});
    EXPECT_TRUE(back == s) << f << "\n" << text;
    EXPECT_EQ(effective_scene_toml(back), text) << f;
    EXPECT_EQ(back.overrides.size(), 2u);
    EXPECT_EQ(back.source, kScenes + f);
  }
  // Odd doubles and Gamma-given intensities survive too.
  const Scene s = parse_scene(edit(12, "gamma = 1.2345678901234567"), "x.toml",
                              {"grains.material.young=123456789.123", "settle.unit=\"J\"",
                               "settle.threshold=3e-9", "settle.kind=\"total\""});
  const Scene back = parse_scene(effective_scene_toml(s), "y.toml", {});
  EXPECT_TRUE(back == s) << effective_scene_toml(s);
  EXPECT_TRUE(back.protocol[0].amplitude.is_gamma);
}

TEST(Scene, RoundTripDetectsADifference) {
  // The comparison the round trip relies on must see a one-ulp change.
  const Scene a = parse_scene(kMinimal, "m.toml", {});
  Scene b = a;
  b.grain.young = std::nextafter(b.grain.young, 1e9);
  EXPECT_FALSE(a == b);
}

TEST(Scene, OverridesApplyAsIfInTheFile) {
  const Scene s = parse_scene(kMinimal, "m.toml",
                              {"grains.count=200", "scene.name=\"renamed\"", "protocol.leg.0.taps=5",
                               "grains.diameters.0=0.0011", "container.wall.friction=0.1",
                               "tap={period=0.047}"});
  EXPECT_EQ(s.count, 200);
  EXPECT_EQ(s.name, "renamed");
  EXPECT_EQ(s.protocol[0].taps, 5);
  EXPECT_EQ(s.diameters[0], 0.0011);
  EXPECT_EQ(s.wall.friction, 0.1);
  EXPECT_EQ(s.wall.young, s.grain.young);
  EXPECT_EQ(s.period, 0.047);
  EXPECT_EQ(s.overrides.size(), 6u);
  EXPECT_EQ(s.overrides[0], "grains.count=200");
  // Overrides are applied in order; the later wins.
  EXPECT_EQ(parse_scene(kMinimal, "m.toml", {"grains.count=7", "grains.count=9"}).count, 9);
}

TEST(Scene, InvalidOverridesNameTheOverride) {
  expect_error(kMinimal, {"--set grains.count=-5: grains.count = -5: must be an integer in [1, "},
               {"grains.count=-5"});
  expect_error(kMinimal, {"--set grains.cont=5: grains.cont = 5: unknown key; did you mean 'grains.count'?"},
               {"grains.cont=5"});
  expect_error(kMinimal, {"--set grains.count: must be KEY=VALUE"}, {"grains.count"});
  expect_error(kMinimal, {"--set scene.name=x: scene.name = x: not a TOML key and value"}, {"scene.name=x"});
  expect_error(kMinimal, {"--set protocol.leg.3.taps=1: protocol.leg.3: protocol.leg is an array of 1 elements"},
               {"protocol.leg.3.taps=1"});
  expect_error(kMinimal, {"--set grains.count.x=1: grains.count = 100: is not a table"}, {"grains.count.x=1"});
  expect_error(kMinimal, {"bad.toml:6: grains.diameters.0 = 0.001: must be < container.diameter = 0.0005 m",
                          "(with --set container.diameter=0.0005)"},
               {"container.diameter=0.0005"});
}

TEST(Scene, MalformedTomlGivesLineAndColumn) {
  expect_error(edit(4, "[grains"), {"bad.toml:4:", "malformed TOML"});
  expect_error(edit(5, "count = = 3"), {"bad.toml:5:", "malformed TOML"});
}

TEST(Scene, NonAsciiOnlyInStringsAndComments) {
  // toml++ 3.3 has undefined behaviour on some non-ASCII characters outside string values (the
  // fuzzer found U+01C7); the loader refuses them first, and keeps them where TOML allows them.
  const Scene s = parse_scene(edit(0, "# caf\xc3\xa9 \xc7\x87\n[scene]\ndescription = \"\xc3\xa9t\xc3\xa9 \xd0\x96 \xc7\x87\"\n"), "u.toml", {});
  EXPECT_EQ(s.description, "\xc3\xa9t\xc3\xa9 \xd0\x96 \xc7\x87");
  EXPECT_TRUE(parse_scene(effective_scene_toml(s), "e.toml", {}) == s);
  expect_error("\xc7\x87", {"bad.toml:1:1: malformed TOML: non-ASCII character outside a string or comment"});
  expect_error(edit(5, "count = 100\xc3\xa9"), {"bad.toml:5:12: malformed TOML: non-ASCII character outside a string or comment"});
  expect_error(edit(5, "count = 1'\xc3\xa9'"), {"bad.toml:5:11: malformed TOML: non-ASCII character outside a string or comment"});
  // A dot inside a number does not start a token either (fuzz: 0.'zz:U+FEDF reached the UB).
  expect_error(edit(5, "count = 0.'zz:\xef\xbb\x9f#'"), {"bad.toml:5:15: malformed TOML: non-ASCII character outside a string or comment"});
  // Nor does a bracket inside one (fuzz: 0x0_V[['U+FEBF).
  expect_error(edit(5, "count = 0x0_V['\xef\xba\xbf'"), {"bad.toml:5:16: malformed TOML: non-ASCII character outside a string or comment"});
  // Nor an equals sign (fuzz: 66='U+F6FF).
  expect_error(edit(5, "count = 66='\xef\x9b\xbf'"), {"bad.toml:5:13: malformed TOML: non-ASCII character outside a string or comment"});
  // A value's own array and strings still are what they look like.
  EXPECT_EQ(parse_scene(edit(0, "[scene]\ndescription = '\xc7\x87'\n"), "q.toml", {}).description, "\xc7\x87");
  expect_error(edit(0, "\"\xc3\xa9\" = 1\n"), {"bad.toml:13:2: malformed TOML: non-ASCII character in a quoted key"});
  expect_error(edit(0, "[scene]\ndescription = \"\"\"a\\\n  \xc3\xa9\"\"\"\n"),
               {"bad.toml:15:3: malformed TOML: non-ASCII character after a line-ending backslash"});
  expect_error(kMinimal, {"--set a.'\xc7\x87'=1: malformed TOML: non-ASCII character in a quoted key"}, {"a.'\xc7\x87'=1"});
}

TEST(Scene, UnknownKeysSuggestTheNearestValidKey) {
  expect_error(edit(2, "diamter = 0.01"),
               {"bad.toml:2: container.diamter = 0.01: unknown key; did you mean 'container.diameter'?"});
  expect_error(edit(4, "[grain]"), {"bad.toml:4: grain = {...}: unknown key; did you mean 'grains'?"});
  expect_error(edit(0, "[grains.material]\nyung = 1e8\n"),
               {"bad.toml:14: grains.material.yung = 100000000: unknown key; did you mean 'grains.material.young'?"});
  expect_error(edit(0, "tap = 3\n"),
               {"bad.toml:13: protocol.leg.0.tap = 3: unknown key; did you mean 'protocol.leg.0.taps'?"});
  expect_error(edit(0, "tap_per_step = 3\n"),
               {"bad.toml:13: protocol.leg.0.tap_per_step = 3: unknown key; did you mean "
                "'protocol.leg.0.taps_per_step'? (not a key of kind = \"fixed\" legs)"});
  expect_error(edit(0, "taps_per_step = 3\n"),
               {"bad.toml:13: protocol.leg.0.taps_per_step = 3: not a key of kind = \"fixed\" legs"});
  expect_error(edit(3, "count = 3"), {"bad.toml:3: container.count = 3: unknown key; did you mean 'grains.count'?"});
  expect_error(edit(0, "[engine]\nskn = 0.0\n"), {"bad.toml:14: engine.skn = 0: unknown key; did you mean 'engine.skin'?"});
  expect_error("name = \"x\"\n" + kMinimal, {"bad.toml:1: name = \"x\": unknown key; did you mean 'scene.name'?"});
}

TEST(Scene, WrongTypesAreRefused) {
  expect_error(edit(5, "count = \"many\""),
               {"bad.toml:5: grains.count = \"many\": must be an integer in [1, 10000000], not a string"});
  expect_error(edit(5, "count = 100.0"), {"bad.toml:5: grains.count = 100: must be an integer", "not a float"});
  expect_error(edit(2, "diameter = true"), {"bad.toml:2: container.diameter = true: must be a number > 0 (m), not a boolean"});
  expect_error(edit(6, "diameters = 0.001"), {"bad.toml:6: grains.diameters = 0.001: must be an array, not a float"});
  expect_error(edit(6, "diameters = [0.001, \"x\"]"), {"bad.toml:6: grains.diameters.1 = \"x\": must be a number"});
  expect_error(edit(0, "[container.wall]\nfriction = [0.5]\n"), {"bad.toml:14: container.wall.friction = [0.5]: must be a number >= 0"});
  std::string no_tap = kMinimal;
  no_tap.erase(no_tap.find("[tap]\n"), std::string("[tap]\nomega = 100.0\n").size());
  expect_error("tap = 3\n" + no_tap, {"bad.toml:1: tap = 3: must be a table ([tap]), not an integer"});
  expect_error(edit(10, "kind = 1"), {"bad.toml:10: protocol.leg.0.kind = 1: must be one of \"fixed\", \"continuous\", \"stepwise\", not an integer"});
  expect_error(edit(10, "kind = \"stepped\""), {"bad.toml:10: protocol.leg.0.kind = \"stepped\": must be one of"});
  expect_error(edit(0, "[output]\nframes_last = 1\n"), {"bad.toml:14: output.frames_last = 1: must be true or false, not an integer"});
}

TEST(Scene, ValuesOutOfRangeAreRefused) {
  // positive sizes
  expect_error(edit(2, "diameter = -0.01"), {"bad.toml:2: container.diameter = -0.01: must be > 0 (m)"});
  expect_error(edit(3, "height = 0"), {"bad.toml:3: container.height = 0: must be > 0 (m)"});
  expect_error(edit(6, "diameters = [0.001, -0.002]"), {"bad.toml:6: grains.diameters.1 = -0.002: must be a finite number > 0 (m)"});
  expect_error(edit(6, "diameters = []"), {"bad.toml:6: grains.diameters = []: must list at least one diameter"});
  expect_error(edit(2, "diameter = nan"), {"bad.toml:2: container.diameter = nan: must be a finite number > 0 (m)"});
  expect_error(edit(2, "diameter = inf"), {"bad.toml:2: container.diameter = inf: must be a finite number"});
  // material
  const auto mat = [](const std::string& line) { return edit(0, "[grains.material]\n" + line + "\n"); };
  expect_error(mat("restitution = 0"), {"bad.toml:14: grains.material.restitution = 0: must be in (0, 1]"});
  expect_error(mat("restitution = 1.5"), {"bad.toml:14: grains.material.restitution = 1.5: must be in (0, 1]"});
  EXPECT_EQ(parse_scene(mat("restitution = 1"), "ok.toml", {}).grain.restitution, 1.0);
  expect_error(mat("friction = -0.1"), {"bad.toml:14: grains.material.friction = -0.1: must be >= 0"});
  expect_error(mat("poisson = 0.5"), {"bad.toml:14: grains.material.poisson = 0.5: must be in (-1, 0.5)"});
  expect_error(mat("poisson = -1"), {"bad.toml:14: grains.material.poisson = -1: must be in (-1, 0.5)"});
  expect_error(mat("young = 0"), {"bad.toml:14: grains.material.young = 0: must be > 0 (Pa)"});
  expect_error(mat("density = -2500"), {"bad.toml:14: grains.material.density = -2500: must be > 0 (kg/m^3)"});
  // fractions
  expect_error(edit(6, "diameters = [0.001, 0.00102]\nfractions = [0.5, 0.6]"),
               {"bad.toml:7: grains.fractions = [0.5, 0.6]: must sum to 1 (they sum to 1.1)"});
  expect_error(edit(6, "diameters = [0.001, 0.00102]\nfractions = [1.0]"),
               {"bad.toml:7: grains.fractions = [1]: must have one number fraction per diameter (2)"});
  expect_error(edit(6, "diameters = [0.001, 0.001]"), {"bad.toml:6: grains.diameters.1 = 0.001: must differ from grains.diameters.0"});
  // grains fit the container; the pile fits below the top
  expect_error(edit(6, "diameters = [0.02]"),
               {"bad.toml:6: grains.diameters.0 = 0.02: must be < container.diameter = 0.01 m"});
  expect_error(edit(5, "count = 100000"),
               {"bad.toml:5: grains.count = 100000: gives a pile", "must be < container.height = 0.05 m"});
  // layers inside the container
  expect_error(edit(0, "[analysis]\nlayers = 3\nz_min = 0.0\nz_max = 0.1\n"),
               {"bad.toml:16: analysis.z_max = 0.1: must be <= container.height = 0.05 m"});
  expect_error(edit(0, "[analysis]\nlayers = 3\nz_min = 0.004\nz_max = 0.002\n"),
               {"bad.toml:16: analysis.z_max = 0.002: must be > analysis.z_min = 0.004 m"});
  expect_error(edit(0, "[analysis]\nlayers = 3\nz_max = 0.004\nwall_band = 0.005\n"),
               {"bad.toml:16: analysis.wall_band = 0.005: must be < the container radius 0.005 m"});
  expect_error(edit(0, "[analysis]\nlayers = 3\n"), {"analysis.z_max = <missing>: required"});
  // tap, settle, pour
  expect_error(edit(8, "omega = 100.0\nperiod = 0.05"), {"bad.toml:9: tap.period = 0.05: give either tap.omega or tap.period, not both"});
  expect_error(edit(0, "[settle]\nmax_time = 0.01\n"), {"bad.toml:14: settle.max_time = 0.01: must be > the tap's half period"});
  expect_error(edit(0, "[settle]\nthreshold = -1\n"), {"bad.toml:14: settle.threshold = -1: must be > 0"});
  expect_error(edit(0, "[settle]\nunit = \"erg\"\n"), {"bad.toml:14: settle.unit = \"erg\": must be one of \"mgd\", \"J\""});
  expect_error(edit(0, "[pour]\nz_min = 0.0001\n"), {"bad.toml:14: pour.z_min = 0.0001: must be >= half the largest diameter"});
  expect_error(edit(0, "[pour]\npacking = 0.01\n"), {"bad.toml:14: pour.packing = 0.01: puts the insertion region's top at"});
  // missing keys
  expect_error(edit(5, ""), {"bad.toml:4: grains.count = <missing>: required"});
  // engine: a step above the stability bound needs the override
  expect_error(edit(0, "[engine]\ndt = 1e-5\n"), {"bad.toml:14: engine.dt = 1e-05: must be <= the stability bound"});
  EXPECT_EQ(parse_scene(edit(0, "[engine]\ndt = 1e-5\ndt_override = true\n"), "ok.toml", {}).dt, 1e-5);
  // output
  expect_error(edit(0, "[output]\ntrace_taps = [0, 3]\n"), {"bad.toml:14: output.trace_taps.1 = 3: must be a tap index in [0, 2]"});
  // run
  expect_error(edit(0, "[run]\nrealizations = 0\n"), {"bad.toml:14: run.realizations = 0: must be an integer in [1, 1000000]"});
  expect_error(edit(0, "[scene]\nname = \"a b\"\n"), {"bad.toml:14: scene.name = \"a b\": must be 1-64 characters"});
}

TEST(Scene, ProtocolValuesAreChecked) {
  expect_error(edit(12, "amplitude = 0"), {"bad.toml:12: protocol.leg.0.amplitude = 0: must be > 0 (m)"});
  expect_error(edit(12, "amplitude = 0.001\ngamma = 2.0"), {"bad.toml:13: protocol.leg.0.gamma = 2: give either"});
  expect_error(edit(12, "amplitude = 1.0"), {"bad.toml:12: protocol.leg.0.amplitude = 1: gives A = 1 m: must be <= container.height"});
  expect_error(edit(11, "taps = 0"), {"bad.toml:11: protocol.leg.0.taps = 0: must be an integer in [1, 5000000]"});
  const std::string stepwise =
      "[[protocol.leg]]\nkind = \"stepwise\"\namplitude_start = 0.001\namplitude_end = 0.002\n"
      "delta_amplitude = 1e-4\ntaps_per_step = 4\n";
  const std::string only_stepwise = kMinimal.substr(0, kMinimal.find("[[protocol.leg]]")) + stepwise;
  expect_error(only_stepwise, {"bad.toml:12: protocol.leg.0.amplitude_end = 0.002: must not exceed the start",
                               "reverse = true"});
  std::string far = only_stepwise;
  far.replace(far.find("amplitude_end = 0.002"), 21, "amplitude_end = 0.0009");
  far.replace(far.find("delta_amplitude = 1e-4"), 22, "delta_amplitude = 2e-4");
  expect_error(far, {"bad.toml:13: protocol.leg.0.delta_amplitude = 0.0002: gives dA = 0.0002 m: must be <= |end - start|",
                     "so the steps reach the end"});
  std::string tiny = only_stepwise;
  tiny.replace(tiny.find("amplitude_end = 0.002"), 21, "amplitude_end = 1e-9");
  tiny.replace(tiny.find("delta_amplitude = 1e-4"), 22, "delta_amplitude = 1e-12");
  expect_error(tiny, {"protocol.leg.0.delta_amplitude = 1e-12: gives", "taps: the leg must have at most 5000000"});
  std::string discard = only_stepwise;
  discard.replace(discard.find("amplitude_end = 0.002"), 21, "amplitude_end = 0.0008");
  expect_error(discard + "discard = 4\n", {"bad.toml:15: protocol.leg.0.discard = 4: must be an integer in [0, 3]"});
  expect_error(discard + "delta_amplitude_2 = 1e-4\n", {"protocol.leg.0.delta_amplitude_2 = 0.0001: needs delta_steps"});
  expect_error(kMinimal + "pile = \"continue\"\n", {"bad.toml:13: protocol.leg.0.pile = \"continue\": must be \"fresh\" for the first leg"});
  expect_error(kMinimal + "name = \"a\"\n[[protocol.leg]]\nkind = \"fixed\"\nname = \"a\"\ntaps = 1\namplitude = 0.001\n",
               {"bad.toml:16: protocol.leg.1.name = \"a\": must differ from the name of protocol.leg.0"});
  expect_error(kMinimal.substr(0, kMinimal.find("[[protocol.leg]]")) + "[protocol]\nleg = 3\n",
               {"bad.toml:10: protocol.leg = 3: must be an array, not an integer"});
}

TEST(Scene, DrawDiametersGivesExactFractionsInSeededOrder) {
  const Scene s = load_scene(kScenes + "paper.toml", {});
  const std::vector<double> a = draw_diameters(s, 1), b = draw_diameters(s, 1), c = draw_diameters(s, 2);
  ASSERT_EQ(a.size(), 60000u);
  EXPECT_EQ(std::count(a.begin(), a.end(), 0.001), 30000);
  EXPECT_EQ(std::count(a.begin(), a.end(), 0.00102), 30000);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  // Shuffled: the first 1000 are not all one size, and neither half is sorted.
  EXPECT_GT(std::count(a.begin(), a.begin() + 1000, 0.001), 400);
  EXPECT_LT(std::count(a.begin(), a.begin() + 1000, 0.001), 600);
  // Largest remainders: thirds of 100 grains are 34, 33, 33.
  const Scene t = parse_scene(edit(6, "diameters = [0.001, 0.0011, 0.0012]\nfractions = [0.3333334, 0.3333333, 0.3333333]"),
                              "t.toml", {});
  const std::vector<double> d = draw_diameters(t, 5);
  EXPECT_EQ(d.size(), 100u);
  EXPECT_EQ(std::count(d.begin(), d.end(), 0.001), 34);
  EXPECT_EQ(std::count(d.begin(), d.end(), 0.0011), 33);
  EXPECT_EQ(std::count(d.begin(), d.end(), 0.0012), 33);
}

TEST(Scene, EngineConfigMapsTheScene) {
  const Scene s = load_scene(kScenes + "paper.toml", {});
  const EngineConfig c = engine_config(s);
  EXPECT_EQ(c.container_radius, 0.012);
  EXPECT_EQ(c.lid, false);
  EXPECT_EQ(c.lid_height, 0.6);
  EXPECT_EQ(c.grain, s.grain);
  EXPECT_EQ(c.gravity, 9.81);
  EXPECT_TRUE(c.moving_walls);
  EXPECT_FALSE(c.tally);  // its energy traces come from the layers' energies, not the ledger
  EXPECT_TRUE(engine_config(load_scene(kScenes + "paper.toml", {"engine.energy_ledger=true"})).tally);
  // The pour from the insertion top (0.26 m) is faster than the strongest tap's 2 A omega.
  EXPECT_DOUBLE_EQ(c.v_max, std::sqrt(2 * 9.81 * pour_z_top(s)));
  EXPECT_GT(c.v_max, 2 * 0.004 * s.omega);
  // A strong tap sets v_max; a gentle scene falls back to 0.1 m/s.
  const Scene strong = parse_scene(edit(12, "amplitude = 0.02"), "s.toml", {"container.height=0.1"});
  EXPECT_DOUBLE_EQ(engine_config(strong).v_max, 2 * 0.02 * 100.0);
  const Scene gentle = parse_scene(edit(12, "amplitude = 1e-5"), "g.toml", {"pour.z_min=0.0005", "pour.packing=0.5"});
  std::printf("  gentle: pour impact %.3f m/s\n", std::sqrt(2 * 9.81 * pour_z_top(gentle)));
  EXPECT_GE(engine_config(gentle).v_max, 0.1);
  EXPECT_FALSE(engine_config(parse_scene(kMinimal.substr(0, kMinimal.find("[[protocol.leg]]")), "p.toml", {})).moving_walls);
}

TEST(Scene, MissingFileIsBadInput) {
  EXPECT_THROW(load_scene("/nonexistent/scene.toml", {}), InputError);
  EXPECT_THROW(load_scene(std::string(TAPDEM_SOURCE_DIR) + "/scenes", {}), InputError);
}

}  // namespace
}  // namespace tapdem
