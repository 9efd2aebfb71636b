// `tapdem bench` end to end on tiny piles: one JSON object with sane fields, a cached pour that
// continues bitwise like a fresh one, a damaged cache re-poured, bad options refused with exit 2.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <variant>
#include <vector>

#include "host/checkpoint.hpp"
#include "test_json.hpp"
#include "test_support.hpp"

namespace {

namespace fs = std::filesystem;
using tapdem::testing::TempDir;

using tapdem::testing::Json;
using tapdem::testing::JsonParser;

struct Outcome {
  int rc;
  std::string out, err;
};

const std::string kCi = std::string(TAPDEM_SOURCE_DIR) + "/scenes/ci.toml";

// stdout and stderr apart: --json must put exactly one object on stdout.
Outcome bench(const TempDir& dir, const std::string& args) {
  const std::string out = (dir.path / "stdout").string(), err = (dir.path / "stderr").string();
  const std::string cmd = std::string("'") + TAPDEM_BINARY + "' bench " + args + " > '" + out + "' 2> '" + err + "'";
  const int status = std::system(cmd.c_str());
  auto slurp = [](const std::string& p) {
    std::ifstream in(p);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  };
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, slurp(out), slurp(err)};
}

Json parse(const Outcome& o) {
  EXPECT_EQ(o.rc, 0) << o.err;
  return JsonParser(o.out).document();
}

std::string cache_opt(const TempDir& dir) { return " --cache '" + (dir.path / "cache").string() + "'"; }

TEST(CliBench, JsonHasEveryFieldWithSaneValues) {
  TempDir dir("tapdem_bench");
  const Json j = parse(bench(dir, "'" + kCi + "' --grains 300 --steps 200 --tap --threads 2 --json" + cache_opt(dir)));
  EXPECT_EQ(j["n_particles"].number(), 300);
  EXPECT_EQ(j["steps"].number(), 200);
  EXPECT_GT(j["wall_s"].number(), 0);
  EXPECT_GT(j["particle_steps_per_s"].number(), 1e4);
  EXPECT_NEAR(j["particle_steps_per_s"].number(), 300 * 200 / j["wall_s"].number(),
              1e-9 * j["particle_steps_per_s"].number());
  EXPECT_GT(j["dt"].number(), 1e-8);
  EXPECT_LT(j["dt"].number(), 1e-5);
  // A twentieth of the largest diameter, from the radius as stored: to 1e-12 m in double, to
  // 1e-10 m (about 16 float ulps of 5.1e-5 m) with float storage.
  EXPECT_NEAR(j["skin"].number(), 0.05 * 0.00102, j["real"].str() == "float" ? 1e-10 : 1e-12);
  EXPECT_EQ(j["threads"].number(), 2);
  EXPECT_TRUE(j["real"].str() == "double" || j["real"].str() == "float") << j["real"].str();
  EXPECT_GE(j["rebuild_fraction"].number(), 0);
  EXPECT_LE(j["rebuild_fraction"].number(), 1);
  // A settled pile: 4-8 contacts per grain plus a few partners within the skin, each pair counted
  // once (the 300-grain ci pile has 2.9; the 10,000-grain paper pile 3.6).
  EXPECT_GE(j["pairs_per_grain"].number(), 1.5);
  EXPECT_LE(j["pairs_per_grain"].number(), 6);
  // Pairs in contact, never more than are listed. Twice this is the mean grain-grain coordination
  // number: about 4 (the isostatic value d + 1 of frictional spheres) in a large settled pile (4.3
  // in the 10,000-grain paper pile), less in this 300-grain one (3.6), where many contacts are
  // with the walls, which it does not count; 7 would be a nearly frictionless crystal.
  if (j.has("contacts_per_grain")) {
    std::printf("contacts_per_grain = %.4f (pairs_per_grain %.4f)\n", j["contacts_per_grain"].number(),
                j["pairs_per_grain"].number());
    EXPECT_LE(j["contacts_per_grain"].number(), j["pairs_per_grain"].number());
    EXPECT_GE(2 * j["contacts_per_grain"].number(), 3);
    EXPECT_LE(2 * j["contacts_per_grain"].number(), 7);
  }
  EXPECT_GT(j["memory_bytes_per_grain"].number(), 100);
  EXPECT_LT(j["memory_bytes_per_grain"].number(), 1e5);
  EXPECT_FALSE(j["memory_method"].str().empty());
  EXPECT_FALSE(j["cached"].boolean());
  const double phi = j["phi_after_pour"].number();
  std::printf("phi_after_pour = %.5f over %g grains (expected in [0.5, 0.7])\n", phi,
              j["bulk_after_pour"]["grains"].number());
  EXPECT_GE(phi, 0.5);
  EXPECT_LE(phi, 0.7);
  EXPECT_GT(j["bulk_after_pour"]["grains"].number(), 20);
  const Json& tap = j["tap"];
  EXPECT_GT(tap["steps"].number(), 0);
  EXPECT_GT(tap["wall_s"].number(), 0);
  EXPECT_GT(tap["particle_steps_per_s"].number(), 1e4);
  EXPECT_TRUE(tap["settled"].boolean());
  EXPECT_GT(tap["settle_time_s"].number(), 2 * M_PI / j["omega"].number() / 2);  // after the half sine
  EXPECT_LE(tap["settle_time_s"].number(), 0.09 + 1e-3);                        // settle.max_time
  EXPECT_GE(tap["rebuild_fraction"].number(), 0);
  EXPECT_LE(tap["rebuild_fraction"].number(), 1);
  EXPECT_GE(tap["phi_after_tap"].number(), 0.5);
  EXPECT_LE(tap["phi_after_tap"].number(), 0.7);
  EXPECT_DOUBLE_EQ(tap["amplitude"].number(), 0.001);  // the scene's first tap
  const auto& trace = tap["ke_trace"].array();
  ASSERT_GT(trace.size(), 100u);  // one sample per ~1e-4 s of a tap longer than 0.0235 s
  double t_prev = -1, peak = 0;
  for (const Json& row : trace) {
    ASSERT_EQ(row.array().size(), 3u);
    const double t = row.array()[0].number(), kt = row.array()[1].number(), kr = row.array()[2].number();
    EXPECT_GT(t, t_prev);
    EXPECT_NEAR(t - t_prev, 1e-4, t_prev < 0 ? 1.0 : 0.5 * j["dt"].number());
    EXPECT_GE(kt, 0);
    EXPECT_GE(kr, 0);
    t_prev = t;
    peak = std::max(peak, kt);
  }
  // The floor launches the pile at A omega = 0.13 m/s: its KE must reach the order of M v^2 / 2.
  std::printf("peak translational KE %.3g J\n", peak);
  EXPECT_GT(peak, 1e-6);
}

TEST(CliBench, CachedPileContinuesBitwiseLikeAFreshPour) {
  TempDir dir("tapdem_bench");
  const std::string args = "'" + kCi + "' --grains 200 --steps 50 --tap --amplitude 0.0005 --json" + cache_opt(dir);
  const Json fresh = parse(bench(dir, args));
  const Outcome second = bench(dir, args);
  const Json cached = parse(second);
  EXPECT_FALSE(fresh["cached"].boolean());
  EXPECT_TRUE(cached["cached"].boolean());
  EXPECT_EQ(fresh["cache_file"].str(), cached["cache_file"].str());
  EXPECT_TRUE(fs::exists(cached["cache_file"].str()));
  EXPECT_EQ(fresh["pour"]["steps"].number(), cached["pour"]["steps"].number());
  EXPECT_EQ(fresh["dt"].number(), cached["dt"].number());
  // The same pile and the same future: every KE sample of the tap agrees to the last bit.
  EXPECT_EQ(fresh["tap"]["steps"].number(), cached["tap"]["steps"].number());
  const auto &a = fresh["tap"]["ke_trace"].array(), &b = cached["tap"]["ke_trace"].array();
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t k = 0; k < a.size(); ++k)
    for (int c = 0; c < 3; ++c) ASSERT_EQ(a[k].array()[c].number(), b[k].array()[c].number()) << k;
  // The pour is not repeated: the second call is faster (it skips ~1e5 steps).
  std::printf("wall: fresh pour %.3g s, cached call skipped it\n", fresh["pour"]["wall_s"].number());
  // A different grain count is a different pile.
  const Json other = parse(bench(dir, "'" + kCi + "' --grains 201 --steps 10 --json" + cache_opt(dir)));
  EXPECT_FALSE(other["cached"].boolean());
  EXPECT_NE(other["cache_file"].str(), fresh["cache_file"].str());
}

// The cache key holds a fingerprint of what this build computes for a few colliding grains, so a
// build whose arithmetic differs in any bit pours afresh (the version string does not change with
// the kernels' bits). Here: the fingerprint is 16 hex digits, the same whatever --threads says (its
// 24 grains run on one thread, below parallel_min_grains, so this checks that no thread count leaks
// into it) and whatever the skin (which moves the rebuilds and the memory order, never a grain's
// state), and it follows the contact law (another friction coefficient gives another one).
TEST(CliBench, CacheKeyHoldsTheBuildsNumericsFingerprint) {
  TempDir dir("tapdem_bench");
  const std::string args = "'" + kCi + "' --grains 120 --steps 10 --json --no-cache";
  const Json one = parse(bench(dir, args + " --threads 1"));
  const Json two = parse(bench(dir, args + " --threads 2"));
  const std::string fp = one["numerics_fingerprint"].str();
  EXPECT_EQ(fp.size(), 16u) << fp;
  EXPECT_EQ(fp.find_first_not_of("0123456789abcdef"), std::string::npos) << fp;
  EXPECT_EQ(two["numerics_fingerprint"].str(), fp);
  for (const char* skin : {"0.0000255", "0.0005"}) {
    const Json s = parse(bench(dir, args + " --set engine.skin=" + skin));
    EXPECT_EQ(s["numerics_fingerprint"].str(), fp) << "skin " << skin;
  }
  const Json other = parse(bench(dir, args + " --set grains.material.friction=0.3"));
  EXPECT_NE(other["numerics_fingerprint"].str(), fp);
  std::printf("numerics fingerprint %s, with friction 0.3: %s\n", fp.c_str(),
              other["numerics_fingerprint"].str().c_str());
}

TEST(CliBench, DamagedCacheIsIgnoredAndPouredAgain) {
  TempDir dir("tapdem_bench");
  const std::string args = "'" + kCi + "' --grains 150 --steps 20 --json" + cache_opt(dir);
  const Json first = parse(bench(dir, args));
  const std::string file = first["cache_file"].str();
  ASSERT_TRUE(fs::exists(file));
  for (const char* damage : {"flip", "truncate"}) {
    if (std::string(damage) == "flip") {
      std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
      f.seekg(0, std::ios::end);
      const auto size = static_cast<std::streamoff>(f.tellg());
      for (std::streamoff at = size / 3; at < size; at += size / 7) {  // bytes inside the datasets
        f.seekg(at);
        char c = 0;
        f.get(c);
        f.seekp(at);
        f.put(static_cast<char>(c ^ 0x5a));
      }
    } else {
      fs::resize_file(file, fs::file_size(file) / 2);
    }
    const Outcome o = bench(dir, args);
    const Json again = parse(o);
    std::printf("%s: %s", damage, o.err.c_str());
    EXPECT_NE(o.err.find("warning"), std::string::npos) << o.err;
    EXPECT_NE(o.err.find("cache"), std::string::npos) << o.err;
    EXPECT_FALSE(again["cached"].boolean());
    EXPECT_EQ(again["pour"]["steps"].number(), first["pour"]["steps"].number());
    EXPECT_EQ(again["pour"]["time_s"].number(), first["pour"]["time_s"].number());
    // ... and the re-poured pile is cached anew.
    EXPECT_TRUE(parse(bench(dir, args))["cached"].boolean());
  }
}

// A pile another build poured (--pile): the cache entry of this build's pour, re-keyed as a build
// of another version, precision, kernel fingerprint and device would have keyed it (its values
// rounded to float when this build is double, as a float build stores them). It is accepted,
// re-settled here with the pour's criterion (at least `consecutive` checks, far fewer steps than
// the pour), reported with its source, and not cached; its phi stays the source's to 2e-3 (the
// re-settling moves grains by far less than a diameter). A key that differs in a scene line (the
// seed), a path that is no file or an empty one, or a file that is no pile is refused with exit 2,
// naming --pile, the value and the rule.
TEST(CliBench, PileOfAnotherBuildIsResettledAndNotCached) {
  TempDir dir("tapdem_bench");
  const std::string scene = "'" + kCi + "' --grains 300 --steps 50 --json";
  const Json own = parse(bench(dir, scene + cache_opt(dir)));
  const tapdem::Checkpoint c = tapdem::read_checkpoint(own["cache_file"].str());
  const std::string& own_key = c.strings.at("key");
  // The cache entry as RUNDIR `name`, with each key line that starts with a prefix replaced.
  auto rekeyed = [&](const std::string& name, const std::vector<std::pair<std::string, std::string>>& lines,
                     bool to_float) {
    tapdem::Checkpoint k = c;
    std::string& key = k.strings.at("key");
    for (const auto& [prefix, line] : lines) {
      const auto at = key.find("\n" + prefix);
      EXPECT_NE(at, std::string::npos) << prefix << " in\n" << key;
      if (at != std::string::npos) key.replace(at + 1, key.find('\n', at + 1) - at - 1, line);
    }
    // A float build's pile holds float values: the double build reads those back.
    if (to_float)
      for (auto& [what, v] : k.engine.reals)
        for (double& value : v) value = static_cast<float>(value);
    fs::create_directories(dir.path / name);
    tapdem::write_checkpoint((dir.path / name).string(), k);
    return tapdem::checkpoint_path((dir.path / name).string(), 0);
  };
  const bool is_double = own["real"].str() == "double";
  const bool on_device = own_key.find("\nuse_device = true\n") != std::string::npos;
  const std::string foreign =
      rekeyed("foreign",
              {{"tapdem ", "tapdem 0.0.0-other"},
               {"sizeof(real) ", is_double ? "sizeof(real) 4" : "sizeof(real) 8"},
               {"numerics ", "numerics 12345"},
               {"device ", "device gpu"},
               {"use_device = ", on_device ? "use_device = false" : "use_device = true"}},
              is_double);

  const fs::path cache2 = dir.path / "cache2";
  const Json j = parse(bench(dir, scene + " --pile '" + foreign + "' --cache '" + cache2.string() + "'"));
  EXPECT_EQ(j["pile_from"]["file"].str(), foreign);
  EXPECT_EQ(j["pile_from"]["real"].str(), is_double ? "float" : "double");
  EXPECT_EQ(j["pile_from"]["pour"]["steps"].number(), own["pour"]["steps"].number());
  EXPECT_FALSE(j["cached"].boolean());
  EXPECT_TRUE(j["pour"]["settled"].boolean());
  const double check_steps = std::round(j["pour"]["settle"]["check_interval"].number() / j["dt"].number());
  EXPECT_GE(j["pour"]["steps"].number(), j["pour"]["settle"]["consecutive"].number() * check_steps - 1);
  EXPECT_LT(j["pour"]["steps"].number(), 0.2 * own["pour"]["steps"].number());
  EXPECT_NEAR(j["phi_after_pour"].number(), own["phi_after_pour"].number(), 2e-3);
  EXPECT_FALSE(fs::exists(cache2) && !fs::is_empty(cache2)) << "a --pile run cached something";
  std::printf("re-settled in %g steps (the pour took %g); phi %.6f against %.6f\n", j["pour"]["steps"].number(),
              own["pour"]["steps"].number(), j["phi_after_pour"].number(), own["phi_after_pour"].number());

  const auto s0 = own_key.find("\nseed ");
  ASSERT_NE(s0, std::string::npos) << own_key;
  const std::string seed = own_key.substr(s0 + 1, own_key.find('\n', s0 + 1) - s0 - 1);
  const std::string other = rekeyed("other-seed", {{"seed ", seed + "1"}}, false);
  const std::string none = (dir.path / "none.h5").string();
  struct Case {
    std::string file, expect;
  };
  for (const Case& e : std::vector<Case>{
           {other, "--pile = " + other + ": was poured for another scene or seed: its key has '" + seed + "1'"},
           {none, "--pile = " + none + ": no such regular file"},
           {dir.path.string(), "--pile = " + dir.path.string() + ": no such regular file"},
           {"", "--pile = '': must be a pile-*.h5 of a tapdem bench pour cache"},
           {kCi, "--pile = " + kCi + ": not a readable tapdem checkpoint"}}) {
    const Outcome o = bench(dir, scene + " --pile '" + e.file + "'" + cache_opt(dir));
    EXPECT_EQ(o.rc, 2) << e.file << "\n" << o.err;
    EXPECT_NE(o.err.find(e.expect), std::string::npos) << o.err;
    EXPECT_TRUE(o.out.empty());
  }
}

TEST(CliBench, BadOptionsExitTwoNamingOptionValueAndRule) {
  TempDir dir("tapdem_bench");
  struct Case {
    std::string args, expect;
  };
  const std::vector<Case> cases = {
      {"--grains 0", "--grains = 0: must be an integer in [1, 10^7]"},
      {"--grains=-5", "--grains = -5: must be an integer in [1, 10^7]"},
      {"--steps=-1", "--steps = -1: must be >= 1"},
      {"--steps 0", "--steps = 0: must be >= 1"},
      {"--threads=-2", "--threads = -2: must be >= 0"},
      {"--device gpu", "--device = gpu: must be 'auto'"},
      {"--amplitude=-0.001", "--amplitude = -0.001: must be > 0"},
      {"--amplitude 1", "--amplitude = 1: must be <= container.height"},
      {"--grains 100000", "--grains = 100000: the scene does not hold that many grains"},
      {"--independent", "--independent with --piles = 1: needs --piles >= 2"},
      {"--independent --piles 2 --tap", "--independent with --tap: only the settled steps are timed"},
  };
  for (const Case& c : cases) {
    const Outcome o = bench(dir, "'" + kCi + "' " + c.args + cache_opt(dir));
    EXPECT_EQ(o.rc, 2) << c.args << "\n" << o.err;
    EXPECT_NE(o.err.find(c.expect), std::string::npos) << c.args << " gave: " << o.err;
    EXPECT_TRUE(o.out.empty()) << c.args;
  }
}

// Two copies of the pile stepped as engines of their own on two threads (--independent) do the
// batched engine's work: the same grains, pairs and contacts, and copies that end bit for bit alike.
TEST(CliBench, IndependentEnginesDoTheBatchedEnginesWork) {
  TempDir dir("tapdem_bench");
  const std::string common = "'" + kCi + "' --grains 300 --steps 100 --piles 2 --threads 2 --json" + cache_opt(dir);
  const Json b = parse(bench(dir, common));
  const Json i = parse(bench(dir, common + " --independent"));
  EXPECT_TRUE(i["independent"].boolean());
  EXPECT_TRUE(i["independent_engines_agree"].boolean());
  EXPECT_EQ(i["n_particles"].number(), 600);
  EXPECT_EQ(i["threads_used"].number(), 2);
  EXPECT_GT(i["particle_steps_per_s"].number(), 0);
  for (const char* k : {"n_particles", "steps", "pairs_per_grain", "contacts_per_grain", "rebuild_fraction"})
    EXPECT_EQ(i[k].number(), b[k].number()) << k;
}

TEST(CliBench, PhiOfDumpsMatchesTheBenchOwnFigure) {
  TempDir dir("tapdem_bench");
  const std::string prefix = (dir.path / "piles" / "t").string();
  const Json j = parse(bench(dir, "'" + kCi + "' --grains 300 --steps 10 --json --dump-prefix '" + prefix + "'" +
                                      cache_opt(dir)));
  for (const char* f : {"-pour.dump", "-pile.data", "-insert.data"}) EXPECT_TRUE(fs::exists(prefix + f)) << f;
  const Json p = parse(bench(dir, "'" + kCi + "' --json --phi-of '" + prefix + "-pour.dump'"));
  const auto& frames = p["frames"].array();
  ASSERT_EQ(frames.size(), 1u);
  // The dump holds the positions to 17 digits, so the same region and the same phi.
  EXPECT_DOUBLE_EQ(frames[0]["bulk"]["phi"].number(), j["phi_after_pour"].number());
  EXPECT_DOUBLE_EQ(frames[0]["bulk"]["z_high"].number(), j["bulk_after_pour"]["z_high"].number());
  EXPECT_EQ(frames[0]["bulk"]["grains"].number(), j["bulk_after_pour"]["grains"].number());
}

}  // namespace
