// The tap runner (see runner.hpp): realizations, pours, taps, settling, analyzers, results,
// checkpoints and resume. Never touches raw loops: the engine is driven through System.
#include "runner.hpp"

#include <omp.h>
#include <unistd.h>

#include <chrono>
#include <functional>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <memory>
#include <optional>
#include <sstream>

#include "analysis/frame.hpp"
#include "analysis/voronoi.hpp"
#include "host/analyzer.hpp"
#include "host/checkpoint.hpp"
#include "host/errors.hpp"
#include "host/h5util.hpp"
#include "host/pour.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"

namespace tapdem {

namespace fs = std::filesystem;

std::uint64_t derive_seed(std::uint64_t base, std::uint64_t a, std::uint64_t b) {
  Rng r(base ^ (0x9E3779B97F4A7C15ull * (a + 1)) ^ (0xC2B2AE3D27D4EB4Full * (b + 1)));
  r.next();
  return r.next();
}

namespace {

using Clock = std::chrono::steady_clock;

// A live line on a terminal, plain log lines (every 10 s) otherwise.
class Progress {
 public:
  explicit Progress(int mode) : live_(mode < 0 ? isatty(STDERR_FILENO) : false), quiet_(mode == 0) {}
  void tap(std::int64_t i, std::int64_t n, const std::string& leg, double gamma, double phi,
           double ps_per_s, double eta_s) {
    if (quiet_) return;
    char buf[256];
    std::snprintf(buf, sizeof buf, "tap %lld/%lld  leg %s  Gamma %.3f  phi %.4f  %.3g particle-steps/s  ETA %s",
                  static_cast<long long>(i), static_cast<long long>(n), leg.c_str(), gamma, phi,
                  ps_per_s, eta(eta_s).c_str());
    if (live_) {
      std::fprintf(stderr, "\r%-110s", buf);
      std::fflush(stderr);
    } else if (Clock::now() - last_ > std::chrono::seconds(10) || i == n) {
      std::fprintf(stderr, "%s\n", buf);
      last_ = Clock::now();
    }
  }
  void note(const std::string& s) {
    if (quiet_) return;
    if (live_) std::fprintf(stderr, "\n");
    std::fprintf(stderr, "%s\n", s.c_str());
  }
  void done() {
    if (live_ && !quiet_) std::fprintf(stderr, "\n");
  }

 private:
  static std::string eta(double s) {
    if (!std::isfinite(s) || s < 0) return "?";
    char b[32];
    std::snprintf(b, sizeof b, "%dh%02dm%02ds", int(s / 3600), int(std::fmod(s, 3600) / 60), int(std::fmod(s, 60)));
    return b;
  }
  bool live_, quiet_;
  Clock::time_point last_{};
};

}  // namespace

std::unique_ptr<System> pour_pile(const Scene& scene, std::uint64_t seed, SettleResult* result) {
  InsertionRegion reg;
  reg.container_radius = pour_radius(scene) + 0.5 * max_diameter(scene);
  reg.z_low = scene.pour_z_min;
  reg.z_high = pour_z_top(scene);
  const auto d = draw_diameters(scene, seed);
  GrainSet g = random_insertion(d, reg, scene.container_height, seed ^ 0x5EEDull);
  auto sys = std::make_unique<System>(engine_config(scene), g);
  const SettleResult s = settle_pile(*sys, scene, scene.pour_settle, false, 0, {});
  if (result) *result = s;
  // Grains fall faster in the pour than anything a tap produces; with an automatic step the taps
  // get the larger step their own speeds allow.
  if (scene.dt == 0) {
    const TimeStep ts = derive_time_step(min_diameter(scene) / 2, max_diameter(scene) / 2, scene.grain,
                                         scene.wall, tap_speed_bound(scene));
    if (ts.dt > sys->dt()) sys->set_time_step(ts.dt);
  }
  return sys;
}

SettleResult settle_pile(System& sys, const Scene& scene, const Settle& c, bool tap,
                         double sample_interval, const std::function<void(double)>& sample) {
  // A tap's time is its own step count (ContainerMotion), so sampling is the same in a batch.
  const double t_pour = sys.time();
  auto elapsed = [&] { return tap ? sys.tap_time() : sys.time() - t_pour; };
  const double dt = sys.dt();
  const double threshold = settle_threshold_total(scene, c);
  const std::int64_t check_steps = std::max<std::int64_t>(1, std::llround(c.check_interval / dt));
  const bool sampling = sample && sample_interval > 0;
  const std::int64_t sample_steps =
      sampling ? std::max<std::int64_t>(1, std::llround(sample_interval / dt)) : check_steps;
  SettleResult r;
  int below = 0;
  std::int64_t n = 0;
  const std::int64_t step0 = sys.stats().steps;
  if (sampling) sample(elapsed());
  for (;;) {
    const std::int64_t until_check = check_steps - n % check_steps;
    const std::int64_t until_sample = sampling ? sample_steps - n % sample_steps : until_check;
    const std::int64_t k = std::min(until_check, until_sample);
    sys.run(k);
    n += k;
    if (sampling && n % sample_steps == 0) sample(elapsed());
    if (n % check_steps != 0) continue;
    if (sys.tap_finished()) {
      sys.kinetic_energy(r.ke_trans, r.ke_rot);
      below = r.ke_trans <= threshold ? below + 1 : 0;
      if (below >= c.consecutive) {
        r.settled = true;
        break;
      }
    }
    if (elapsed() >= c.max_time) break;
  }
  r.time = elapsed();
  r.steps = sys.stats().steps - step0;
  return r;
}

namespace {

class Runner {
 public:
  Runner(Scene scene, RunOptions opt, std::string dir)
      : scene_(std::move(scene)), opt_(std::move(opt)), dir_(std::move(dir)),
        schedule_(build_schedule(scene_)), analyzers_(make_analyzers(scene_)), progress_(opt_.progress) {
    if (opt_.realization >= scene_.realizations)
      throw InputError("--realization = " + std::to_string(opt_.realization) + ": must be < run.realizations = " +
                       std::to_string(scene_.realizations));
    first_r_ = opt_.realization >= 0 ? opt_.realization : 0;
    last_r_ = opt_.realization >= 0 ? opt_.realization : scene_.realizations - 1;
    for (const auto& a : analyzers_) sampling_ = sampling_ || a->sample_interval() > 0;
    // Pours needed before each tap: the initial one plus one per later leg that starts fresh.
    int p = 1;
    for (std::size_t j = 0; j < schedule_.size(); ++j) {
      if (j > 0 && schedule_[j].leg != schedule_[j - 1].leg && scene_.protocol[schedule_[j].leg].fresh) ++p;
      pours_needed_.push_back(p);
    }
  }

  void create_results() {
    std::vector<double> lo, hi;
    for (int k = 0; k < scene_.layers; ++k) {
      const double h = (scene_.layer_z_max - scene_.layer_z_min) / scene_.layers;
      lo.push_back(scene_.layer_z_min + k * h);
      hi.push_back(k + 1 == scene_.layers ? scene_.layer_z_max : scene_.layer_z_min + (k + 1) * h);
    }
    std::map<std::string, std::string> attrs;
    std::string ov;
    for (const auto& o : scene_.overrides) ov += (ov.empty() ? "" : "\n") + o;
    attrs["overrides"] = ov;
    attrs["realization_option"] = std::to_string(opt_.realization);
    attrs["threads"] = std::to_string(omp_get_max_threads());
    results_.emplace(ResultsFile::create(dir_, effective_scene_toml(scene_), lo, hi, attrs));
    r_ = first_r_;
    index_ = 0;
    pours_ = 0;
  }

  void resume_from_checkpoint() {
    std::string warning;
    Checkpoint c = read_latest_checkpoint(dir_, &warning);
    if (!warning.empty()) progress_.note("tapdem: warning: " + warning);
    auto get = [&](const char* k) {
      auto it = c.ints.find(k);
      if (it == c.ints.end() || it->second.size() != 1)
        throw IoError("checkpoint in " + dir_ + ": missing '" + std::string(k) + "'");
      return it->second[0];
    };
    r_ = static_cast<int>(get("realization"));
    index_ = get("next_index");
    pours_ = static_cast<int>(get("pours"));
    results_.emplace(ResultsFile::open_for_resume(dir_, c.completed_taps));
    for (const auto& w : results_->warnings()) progress_.note("tapdem: warning: " + w);
    // An engine of the right shape (same grains, same kernel instance), then its exact state.
    sys_ = std::make_unique<System>(engine_config(scene_), placeholder_grains());
    sys_->restore(c.engine);
    resumed_from_ = (r_ - first_r_) * static_cast<std::int64_t>(schedule_.size()) + index_;
    progress_.note("tapdem: resuming " + dir_ + " at realization " + std::to_string(r_) + ", tap " +
                   std::to_string(index_) + " of " + std::to_string(schedule_.size()) + " (" +
                   std::to_string(c.completed_taps) + " taps done)");
  }

  int run() {
    const auto t0 = Clock::now();
    const std::int64_t total = static_cast<std::int64_t>(schedule_.size()) * (last_r_ - first_r_ + 1);
    for (; r_ <= last_r_; ++r_, index_ = 0, pours_ = 0) {
      for (; index_ < static_cast<std::int64_t>(schedule_.size()); ++index_) {
        const TapSpec& spec = schedule_[static_cast<std::size_t>(index_)];
        if (pours_ < pours_needed_[static_cast<std::size_t>(index_)]) {
          pour();
          checkpoint();
        }
        run_tap(spec);
        const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
        const double rate = static_cast<double>(particle_steps_) / std::max(wall, 1e-9);
        const std::int64_t finished = (r_ - first_r_) * static_cast<std::int64_t>(schedule_.size()) + index_ + 1;
        progress_.tap(finished, total, scene_.protocol[spec.leg].name, spec.gamma, last_phi_, rate,
                      wall / static_cast<double>(finished - resumed_from_) *
                          static_cast<double>(total - finished));
      }
      sys_.reset();
    }
    progress_.done();
    return kExitOk;
  }

 private:
  GrainSet placeholder_grains() const {
    const auto d = draw_diameters(scene_, derive_seed(scene_.seed, static_cast<std::uint64_t>(r_)));
    return lattice_column(d, 0.5 * scene_.container_diameter, 0.0, max_diameter(scene_) * 1.01, 1);
  }

  void pour() {
    const std::uint64_t seed = derive_seed(scene_.seed, static_cast<std::uint64_t>(r_),
                                           static_cast<std::uint64_t>(pours_));
    SettleResult s;
    settled_.reset();
    sys_ = pour_pile(scene_, seed, &s);
    particle_steps_ += s.steps * sys_->size();
    ++pours_;
    if (!s.settled)
      progress_.note("tapdem: warning: realization " + std::to_string(r_) + ": the pour did not settle within " +
                     format_value(scene_.pour_settle.max_time) + " s (translational KE " + format_value(s.ke_trans) + " J)");
  }

  SettleResult settle(const Settle& c, bool tap) {
    std::function<void(double)> sampler;
    double interval = 0;
    if (tap && sampling_) {
      for (const auto& a : analyzers_)
        if (a->sample_interval() > 0) interval = interval > 0 ? std::min(interval, a->sample_interval()) : a->sample_interval();
      sampler = [this](double t) {
        for (const auto& a : analyzers_)
          if (a->sample_interval() > 0) a->sample(t, *sys_);
      };
    }
    const SettleResult r = settle_pile(*sys_, scene_, c, tap, interval, sampler);
    particle_steps_ += r.steps * sys_->size();
    return r;
  }

  void run_tap(const TapSpec& spec) {
    System& sys = *sys_;
    const std::int64_t tap = static_cast<std::int64_t>(r_) * static_cast<std::int64_t>(schedule_.size()) + index_;
    const TapContext ctx{scene_, spec, tap, index_, r_};
    if (!analyzers_.empty()) {
      // The pile has not moved since the previous tap's settled frame: reuse it.
      if (!settled_) settled_ = make_frame(sys);
      for (const auto& a : analyzers_) a->before_tap(ctx, *settled_, sys);
      settled_.reset();
    }
    sys.start_tap(spec.amplitude, scene_.omega);
    const SettleResult s = settle(scene_.settle, true);
    if (!s.settled)
      progress_.note("tapdem: warning: tap " + std::to_string(tap) + " (Gamma " + format_value(spec.gamma) +
                     ") reached settle.max_time = " + format_value(scene_.settle.max_time) +
                     " s before the pile was static (translational KE " + format_value(s.ke_trans) + " J)");
    TapRecord rec;
    rec.realization = r_;
    rec.leg = spec.leg;
    rec.step = spec.step;
    rec.tap = tap;
    rec.amplitude = spec.amplitude;
    rec.gamma = spec.gamma;
    rec.steps = s.steps;
    rec.settle_time = s.time;
    rec.ke_final = s.ke_trans + s.ke_rot;
    rec.settled = s.settled;
    const bool last = index_ + 1 == static_cast<std::int64_t>(schedule_.size());
    const bool keep_frame = (scene_.frames_every > 0 && index_ % scene_.frames_every == 0) || (last && scene_.frames_last);
    if (!analyzers_.empty() || keep_frame) {
      settled_ = make_frame(sys);
      for (const auto& a : analyzers_) a->after_tap(ctx, *settled_, rec, *results_);
      if (keep_frame) write_frame(tap, *settled_);
    }
    last_phi_ = rec.phi_pile;
    results_->append_tap(rec);
    ++index_;  // the checkpoint records the next tap to run
    const bool due = scene_.checkpoint_every > 0 && (index_ % scene_.checkpoint_every == 0 || last);
    if (due) checkpoint();
    --index_;
  }

  void write_frame(std::int64_t tap, const analysis::Frame& f) {
    FrameData d;
    d.x = f.x; d.y = f.y; d.z = f.z; d.radius = f.radius; d.id = f.id;
    d.vx = f.vx; d.vy = f.vy; d.vz = f.vz;
    d.container_radius = f.container_radius;
    d.floor_z = f.floor_z;
    d.time = sys_->time();
    if (scene_.layers > 0) {
      const auto lab = analysis::layer_labels(f, layer_spec(scene_), f.container_radius);
      d.layer.assign(lab.begin(), lab.end());
    } else {
      d.layer.assign(f.size(), -1);
    }
    results_->write_frame(tap, d);
  }

  void checkpoint() {
    Checkpoint c;
    c.engine = sys_->snapshot();
    c.completed_taps = results_->completed_taps();
    c.ints["realization"] = {r_};
    c.ints["next_index"] = {index_};
    c.ints["pours"] = {pours_};
    write_checkpoint(dir_, c);
  }

  Scene scene_;
  RunOptions opt_;
  std::string dir_;
  std::vector<TapSpec> schedule_;
  std::vector<std::unique_ptr<Analyzer>> analyzers_;
  std::vector<int> pours_needed_;
  Progress progress_;
  std::unique_ptr<System> sys_;
  std::optional<analysis::Frame> settled_;  // the static pile after the last tap, if taken
  std::optional<ResultsFile> results_;
  bool sampling_ = false;
  int first_r_ = 0, last_r_ = 0, r_ = 0, pours_ = 0;
  std::int64_t index_ = 0, particle_steps_ = 0, resumed_from_ = 0;
  double last_phi_ = NAN;
};

void prepare_run_dir(const std::string& dir, bool overwrite) {
  if (dir.empty()) throw InputError("--out = '': must name a run directory");
  std::error_code ec;
  if (fs::exists(dir, ec)) {
    if (!fs::is_directory(dir, ec))
      throw InputError("--out = " + dir + ": exists and is not a directory");
    if (!fs::is_empty(dir, ec) && !overwrite)
      throw InputError("--out = " + dir + ": the run directory exists and is not empty; pass --overwrite to "
                       "replace it, or continue it with `tapdem resume " + dir + "`");
    if (overwrite)
      for (const auto& e : fs::directory_iterator(dir)) {
        const std::string n = e.path().filename().string();
        if (n == "results.h5" || n == "results.xmf" || n == "scene.toml" || n.rfind("checkpoint", 0) == 0)
          fs::remove(e.path(), ec);
      }
  } else {
    fs::create_directories(dir, ec);
    if (ec) throw IoError("cannot create run directory " + dir + ": " + ec.message());
  }
  const std::string probe = dir + "/.tapdem-write-test";
  {
    std::ofstream f(probe);
    if (!f) throw IoError("run directory " + dir + " is not writable");
  }
  fs::remove(probe, ec);
}

void apply_threads(int threads) {
  if (threads < 0) throw InputError("--threads = " + std::to_string(threads) + ": must be >= 0 (0: all cores)");
  if (threads > 0) omp_set_num_threads(threads);
}

}  // namespace

int run_scene(const Scene& scene, const RunOptions& opt) {
  apply_threads(opt.threads);
  Runner runner(scene, opt, opt.out_dir);  // validates options before anything is written
  prepare_run_dir(opt.out_dir, opt.overwrite);
  write_text_atomically(opt.out_dir + "/scene.toml", effective_scene_toml(scene));
  runner.create_results();
  return runner.run();
}

int resume_run(const std::string& dir, const RunOptions& opt) {
  apply_threads(opt.threads);
  const std::string path = ResultsFile::file_path(dir);
  std::error_code ec;
  if (!fs::exists(path, ec)) throw InputError("RUNDIR = " + dir + ": holds no results.h5 to resume");
  std::string text, realization;
  {
    h5::File f = h5::open_file(path, false);
    text = h5::read_attr_string(f.get(), "scene");
    if (h5::has_attr(f.get(), "realization_option")) realization = h5::read_attr_string(f.get(), "realization_option");
  }
  Scene scene = parse_scene(text, path + ":/scene", {});
  RunOptions o = opt;
  o.out_dir = dir;
  o.realization = realization.empty() ? -1 : std::stoi(realization);
  Runner runner(scene, o, dir);
  runner.resume_from_checkpoint();
  return runner.run();
}

std::string run_info(const std::string& dir) {
  std::ostringstream o;
  o << describe(dir);
  // How far it got: completed rows against the taps the scene schedules for this run.
  const std::string path = ResultsFile::file_path(dir);
  try {
    std::string text, realization;
    {
      h5::File f = h5::open_file(path, false);
      text = h5::read_attr_string(f.get(), "scene");
      if (h5::has_attr(f.get(), "realization_option"))
        realization = h5::read_attr_string(f.get(), "realization_option");
    }
    const Scene scene = parse_scene(text, path + ":/scene", {});
    const bool one = !realization.empty() && std::stoi(realization) >= 0;
    const auto total = static_cast<std::int64_t>(build_schedule(scene).size()) * (one ? 1 : scene.realizations);
    const std::int64_t done = ResultsFile::completed_taps(path);
    o << "progress: " << done << " of " << total << " taps (" << std::fixed << std::setprecision(1)
      << 100.0 * static_cast<double>(done) / static_cast<double>(std::max<std::int64_t>(total, 1))
      << " %)" << (done >= total ? ", finished" : ", continue with `tapdem resume " + dir + "`") << "\n";
    o.unsetf(std::ios::fixed);
  } catch (const std::exception& e) {
    o << "progress: unknown (" << e.what() << ")\n";
  }
  const auto cps = list_checkpoints(dir);
  o << "checkpoints: " << cps.size();
  for (const auto& c : cps) o << "\n  " << c;
  o << "\n";
  return o.str();
}

}  // namespace tapdem
