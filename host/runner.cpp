// The tap runner (see runner.hpp): realizations, pours, taps, settling, analyzers, results,
// checkpoints and resume. Never touches raw loops: the engine is driven through System.
#include "runner.hpp"

#include <omp.h>
#include <unistd.h>

#include <chrono>
#include <exception>
#include <functional>
#include <limits>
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

std::unique_ptr<System> pour_pile(const Scene& scene, std::uint64_t seed, SettleResult* result, bool one_thread) {
  InsertionRegion reg;
  reg.container_radius = pour_radius(scene) + 0.5 * max_diameter(scene);
  reg.z_low = scene.pour_z_min;
  reg.z_high = pour_z_top(scene);
  const auto d = draw_diameters(scene, seed);
  GrainSet g = random_insertion(d, reg, scene.container_height, seed ^ 0x5EEDull);
  EngineConfig cfg = engine_config(scene);
  if (one_thread) cfg.parallel_min_grains = std::numeric_limits<int>::max();  // from the first list build on
  auto sys = std::make_unique<System>(cfg, g);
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

// The results file of a run: layer bounds, overrides and how it is run.
ResultsFile create_results_file(const Scene& scene, const RunOptions& opt, const std::string& dir) {
  std::vector<double> lo, hi;
  for (int k = 0; k < scene.layers; ++k) {
    const double h = (scene.layer_z_max - scene.layer_z_min) / scene.layers;
    lo.push_back(scene.layer_z_min + k * h);
    hi.push_back(k + 1 == scene.layers ? scene.layer_z_max : scene.layer_z_min + (k + 1) * h);
  }
  std::map<std::string, std::string> attrs;
  std::string ov;
  for (const auto& o : scene.overrides) ov += (ov.empty() ? "" : "\n") + o;
  attrs["overrides"] = ov;
  attrs["realization_option"] = std::to_string(opt.realization);
  attrs["threads"] = std::to_string(omp_get_max_threads());
  attrs["batch"] = std::to_string(std::max(1, opt.batch));
  return ResultsFile::create(dir, effective_scene_toml(scene), lo, hi, attrs);
}

// Pours needed before each tap of the schedule: the initial one plus one per later leg that
// starts fresh.
std::vector<int> pours_needed(const Scene& scene, const std::vector<TapSpec>& schedule) {
  std::vector<int> out;
  int p = 1;
  for (std::size_t j = 0; j < schedule.size(); ++j) {
    if (j > 0 && schedule[j].leg != schedule[j - 1].leg && scene.protocol[schedule[j].leg].fresh) ++p;
    out.push_back(p);
  }
  return out;
}

// An engine of the right shape for a realization (its grain sizes), to restore a snapshot into.
GrainSet placeholder_grains(const Scene& scene, int realization) {
  const auto d = draw_diameters(scene, derive_seed(scene.seed, static_cast<std::uint64_t>(realization)));
  return lattice_column(d, 0.5 * scene.container_diameter, 0.0, max_diameter(scene) * 1.01, 1);
}

TapRecord tap_record(int realization, const TapSpec& spec, std::int64_t tap, const SettleResult& s) {
  TapRecord rec;
  rec.realization = realization;
  rec.leg = spec.leg;
  rec.step = spec.step;
  rec.tap = tap;
  rec.amplitude = spec.amplitude;
  rec.gamma = spec.gamma;
  rec.steps = s.steps;
  rec.settle_time = s.time;
  rec.ke_final = s.ke_trans + s.ke_rot;
  rec.settled = s.settled;
  return rec;
}

FrameData frame_data(const Scene& scene, const analysis::Frame& f, double time) {
  FrameData d;
  d.x = f.x; d.y = f.y; d.z = f.z; d.radius = f.radius; d.id = f.id;
  d.vx = f.vx; d.vy = f.vy; d.vz = f.vz;
  d.container_radius = f.container_radius;
  d.floor_z = f.floor_z;
  d.time = time;
  if (scene.layers > 0) {
    const auto lab = analysis::layer_labels(f, layer_spec(scene), f.container_radius);
    d.layer.assign(lab.begin(), lab.end());
  } else {
    d.layer.assign(f.size(), -1);
  }
  return d;
}

std::string unsettled_warning(std::int64_t tap, const TapSpec& spec, const Scene& scene, const SettleResult& s) {
  return "tapdem: warning: tap " + std::to_string(tap) + " (Gamma " + format_value(spec.gamma) +
         ") reached settle.max_time = " + format_value(scene.settle.max_time) +
         " s before the pile was static (translational KE " + format_value(s.ke_trans) + " J)";
}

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
    pours_needed_ = pours_needed(scene_, schedule_);
  }

  void create_results() {
    results_.emplace(create_results_file(scene_, opt_, dir_));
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
    sys_ = std::make_unique<System>(engine_config(scene_), placeholder_grains(scene_, r_));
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
    if (!s.settled) progress_.note(unsettled_warning(tap, spec, scene_, s));
    TapRecord rec = tap_record(r_, spec, tap, s);
    const bool last = index_ + 1 == static_cast<std::int64_t>(schedule_.size());
    const bool keep_frame = (scene_.frames_every > 0 && index_ % scene_.frames_every == 0) || (last && scene_.frames_last);
    if (!analyzers_.empty() || keep_frame) {
      settled_ = make_frame(sys);
      for (const auto& a : analyzers_) a->after_tap(ctx, *settled_, rec, *results_);
      if (keep_frame) results_->write_frame(tap, frame_data(scene_, *settled_, sys.time()));
    }
    last_phi_ = rec.phi_pile;
    results_->append_tap(rec);
    ++index_;  // the checkpoint records the next tap to run
    const bool due = scene_.checkpoint_every > 0 && (index_ % scene_.checkpoint_every == 0 || last);
    if (due) checkpoint();
    --index_;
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

}  // namespace

void side_by_side(int count, int threads, const std::function<void(int)>& fn) {
  if (threads <= 1 || count <= 1) {
    for (int q = 0; q < count; ++q) fn(q);
    return;
  }
  std::vector<std::exception_ptr> failed(static_cast<std::size_t>(count));
#pragma omp parallel for num_threads(std::min(threads, count)) schedule(static)
  for (int q = 0; q < count; ++q) {
    try {
      fn(q);
    } catch (...) {  // an exception may not leave the region
      failed[static_cast<std::size_t>(q)] = std::current_exception();
    }
  }
  for (const auto& f : failed)
    if (f) std::rethrow_exception(f);
}

int batch_engines(int piles, std::int64_t grains_per_pile, int threads, int requested,
                  std::int64_t parallel_min_grains, bool offload) {
  if (offload) return 1;
  int e = requested;
  if (e == 0) {
    const bool one_thread = static_cast<std::int64_t>(piles) * grains_per_pile < parallel_min_grains;
    e = threads > 1 && (piles % threads == 0 || one_thread) ? threads : 1;
  }
  return std::max(1, std::min(e, piles));
}

namespace {

// --engines: how many engines a batch is dealt out to, stepped side by side by the host threads.
// `resuming`: the batch is the run directory's, not an option of the command.
void check_engines_option(const RunOptions& o, bool resuming = false) {
  if (o.engines == 0) return;
  const std::string v = "--engines = " + std::to_string(o.engines);
  if (o.engines < 0) throw InputError(v + ": must be >= 0 (0: one engine per host thread where they divide the batch)");
  if (o.batch <= 1)
    throw InputError(resuming ? v + ": RUNDIR = " + o.out_dir + " was not run batched (--batch), so it has no batch to deal out; drop --engines"
                              : v + " with --batch = " + std::to_string(o.batch) +
                                    ": engines share out a batch; give --batch B >= 2, or drop --engines");
  if (o.engines > o.batch)
    throw InputError(v + " with --batch = " + std::to_string(o.batch) + ": must be at most the batch (each engine holds a pile or more)");
  if (TAPDEM_OFFLOAD && o.engines > 1)
    throw InputError(v + ": not in an offload build, where one batched engine fills the device (engines stepped side by side "
                     "share its host-parallel switch, kernels/config.hpp); use --engines 1 or a host build");
}

// Pile q's names in a batch checkpoint, "p<q>.". Appended piece by piece: GCC 12 warns
// (-Wrestrict, a false positive) on "p" + std::to_string(q) + ".".
std::string pile_prefix(std::size_t q) {
  std::string pre = "p";
  pre += std::to_string(q);
  pre += '.';
  return pre;
}

// Realizations in groups of opt.batch, each group stepped as one batched engine, or dealt out to
// several engines that host threads step side by side (opt.engines). Every pile keeps its own
// protocol position, settling state and analyzers, and runs exactly the steps it would run alone
// (System guarantees the trajectory; this class mirrors settle_pile per pile), so how the piles are
// dealt out changes no number. Checkpoints hold each pile's state at its own last tap boundary, so
// a resume repeats no tap and loses none.
class BatchRunner {
 public:
  BatchRunner(Scene scene, RunOptions opt, std::string dir)
      : scene_(std::move(scene)), opt_(std::move(opt)), dir_(std::move(dir)),
        schedule_(build_schedule(scene_)), progress_(opt_.progress) {
    if (opt_.batch < 1 || opt_.batch > kMaxPiles)
      throw InputError("--batch = " + std::to_string(opt_.batch) + ": must be between 1 and " +
                       std::to_string(kMaxPiles) + " realizations per batch");
    if (opt_.realization >= 0)
      throw InputError("--batch = " + std::to_string(opt_.batch) + " with --realization = " +
                       std::to_string(opt_.realization) + ": a batch runs several realizations; drop one of the two");
    pours_needed_ = pours_needed(scene_, schedule_);
  }

  void create_results() {
    results_.emplace(create_results_file(scene_, opt_, dir_));
    group_first_ = 0;
  }

  void resume_from_checkpoint() {
    std::string warning;
    Checkpoint c = read_latest_checkpoint(dir_, &warning);
    if (!warning.empty()) progress_.note("tapdem: warning: " + warning);
    auto get = [&](const char* k) -> const std::vector<std::int64_t>& {
      auto it = c.ints.find(k);
      if (it == c.ints.end()) throw IoError("checkpoint in " + dir_ + ": missing '" + std::string(k) + "'");
      return it->second;
    };
    const auto& g = get("batch_group");
    if (g.size() != 2) throw IoError("checkpoint in " + dir_ + ": 'batch_group' is malformed");
    group_first_ = static_cast<int>(g[0]);
    const auto &pr = get("pile_realization"), &pi = get("pile_next_index"), &pp = get("pile_pours");
    const std::size_t n = static_cast<std::size_t>(g[1]);
    if (pr.size() != n || pi.size() != n || pp.size() != n)
      throw IoError("checkpoint in " + dir_ + ": pile tables do not match the group size");
    results_.emplace(ResultsFile::open_for_resume(dir_, c.completed_taps));
    for (const auto& w : results_->warnings()) progress_.note("tapdem: warning: " + w);
    std::vector<std::unique_ptr<System>> solos;
    piles_.clear();
    for (std::size_t q = 0; q < n; ++q) {
      Pile p;
      p.r = static_cast<int>(pr[q]);
      p.index = pi[q];
      p.pours = static_cast<int>(pp[q]);
      // A pile that had run its whole schedule waits for the group's others; it must not be
      // launched again (it was, before 2026-12-24: a kill then gave rows past the schedule).
      p.finished = p.index >= static_cast<std::int64_t>(schedule_.size());
      p.analyzers = make_analyzers(scene_);
      System::Snapshot snap;
      const std::string pre = pile_prefix(q);
      for (const auto& [k, v] : c.engine.reals)
        if (k.rfind(pre, 0) == 0) snap.reals[k.substr(pre.size())] = v;
      for (const auto& [k, v] : c.engine.ints)
        if (k.rfind(pre, 0) == 0) snap.ints[k.substr(pre.size())] = v;
      auto sys = std::make_unique<System>(engine_config(scene_), placeholder_grains(scene_, p.r));
      sys->restore(snap);
      p.boundary = std::move(snap);
      piles_.push_back(std::move(p));
      solos.push_back(std::move(sys));
    }
    form_batch(solos);
    note_engines();
    resumed_ = true;
    resumed_from_ = c.completed_taps;
    done_rows_ = c.completed_taps;
    progress_.note("tapdem: resuming " + dir_ + " (batched, realizations " + std::to_string(pr.front()) + "-" +
                   std::to_string(pr.back()) + ", " + std::to_string(c.completed_taps) + " taps done)");
  }

  int run() {
    t0_ = Clock::now();
    const int last = scene_.realizations - 1;
    for (; group_first_ <= last; group_first_ += opt_.batch) {
      if (!resumed_) start_group(group_first_, std::min(last, group_first_ + opt_.batch - 1));
      resumed_ = false;
      run_group();
      eng_.clear();
    }
    progress_.done();
    return kExitOk;
  }

 private:
  struct Pile {
    int r = 0, pours = 0;
    std::int64_t index = 0;  // next tap of the schedule
    bool in_tap = false, finished = false;
    int below = 0;
    SettleResult s;
    std::vector<std::unique_ptr<Analyzer>> analyzers;
    std::optional<analysis::Frame> settled;
    System::Snapshot boundary;  // this pile alone at its last tap boundary
  };

  std::int64_t total_taps() const {
    return static_cast<std::int64_t>(schedule_.size()) * scene_.realizations;
  }

  std::uint64_t pour_seed(const Pile& p) const {
    return derive_seed(scene_.seed, static_cast<std::uint64_t>(p.r), static_cast<std::uint64_t>(p.pours));
  }

  std::unique_ptr<System> pour(Pile& p) {
    SettleResult s;
    auto sys = pour_pile(scene_, pour_seed(p), &s);
    return poured(p, std::move(sys), s);
  }

  // The bookkeeping of a pour, on the calling thread.
  std::unique_ptr<System> poured(Pile& p, std::unique_ptr<System> sys, const SettleResult& s) {
    particle_steps_ += s.steps * sys->size();
    ++p.pours;
    p.settled.reset();
    if (!s.settled)
      progress_.note("tapdem: warning: realization " + std::to_string(p.r) + ": the pour did not settle within " +
                     format_value(scene_.pour_settle.max_time) + " s (translational KE " + format_value(s.ke_trans) + " J)");
    p.boundary = sys->snapshot();
    return sys;
  }

  void start_group(int first, int last) {
    piles_.clear();
    for (int r = first; r <= last; ++r) {
      Pile p;
      p.r = r;
      p.analyzers = make_analyzers(scene_);
      piles_.push_back(std::move(p));
    }
    const int n = static_cast<int>(piles_.size());
    std::vector<std::unique_ptr<System>> solos(static_cast<std::size_t>(n));
    std::vector<SettleResult> res(solos.size());
    // With engines side by side the pours are too, each on one thread (a pour's numbers do not
    // depend on how many threads run it); with one engine, one after another on all threads.
    const bool apart = engines_for(n) > 1;
    side_by_side(n, apart ? omp_get_max_threads() : 1, [&](int q) {
      const auto u = static_cast<std::size_t>(q);
      solos[u] = pour_pile(scene_, pour_seed(piles_[u]), &res[u], apart);
    });
    for (int q = 0; q < n; ++q) {
      const auto u = static_cast<std::size_t>(q);
      solos[u] = poured(piles_[u], std::move(solos[u]), res[u]);
    }
    form_batch(solos);
    note_engines();
    checkpoint();
  }

  // How the group is stepped, for the log: the automatic choice should be visible.
  void note_engines() {
    const int threads = omp_get_max_threads();
    std::string how = eng_.size() > 1
                          ? std::to_string(eng_.size()) + " engines stepped side by side on " +
                                std::to_string(std::min<int>(static_cast<int>(eng_.size()), threads)) + " threads"
                          : "one batched engine on " + std::to_string(threads) + (threads > 1 ? " threads" : " thread");
    progress_.note("tapdem: realizations " + std::to_string(piles_.front().r) + "-" + std::to_string(piles_.back().r) +
                   ": " + how);
  }

  int engines_for(int n) const {
    return batch_engines(n, scene_.count, omp_get_max_threads(), opt_.engines,
                         engine_config(scene_).parallel_min_grains, TAPDEM_OFFLOAD);
  }

  // The group's piles as engines: contiguous runs of piles, as even as they go.
  void form_batch(std::vector<std::unique_ptr<System>>& solos) {
    const int n = static_cast<int>(solos.size());
    const int engines = engines_for(n);
    eng_.clear();
    eng_of_.assign(solos.size(), 0);
    loc_of_.assign(solos.size(), 0);
    for (int e = 0, q0 = 0; e < engines; ++e) {
      const int q1 = q0 + n / engines + (e < n % engines ? 1 : 0);
      std::vector<System*> raw;
      for (int q = q0; q < q1; ++q) {
        raw.push_back(solos[static_cast<std::size_t>(q)].get());
        eng_of_[static_cast<std::size_t>(q)] = e;
        loc_of_[static_cast<std::size_t>(q)] = q - q0;
      }
      eng_.push_back(System::batch(raw));
      // One engine a thread: its own loops stay on the thread that steps it.
      eng_.back()->set_parallel_min_grains(engines > 1 ? std::numeric_limits<int>::max()
                                                       : engine_config(scene_).parallel_min_grains);
      q0 = q1;
    }
    const double dt = eng_[0]->dt();
    check_steps_ = std::max<std::int64_t>(1, std::llround(scene_.settle.check_interval / dt));
    interval_ = 0;
    for (const auto& a : piles_[0].analyzers)
      if (a->sample_interval() > 0) interval_ = interval_ > 0 ? std::min(interval_, a->sample_interval()) : a->sample_interval();
    sample_steps_ = interval_ > 0 ? std::max<std::int64_t>(1, std::llround(interval_ / dt)) : 0;
    threshold_ = settle_threshold_total(scene_, scene_.settle);
  }

  // Pile q's engine and its index there.
  System& sys(int q) const { return *eng_[static_cast<std::size_t>(eng_of_[static_cast<std::size_t>(q)])]; }
  int loc(int q) const { return loc_of_[static_cast<std::size_t>(q)]; }

  TapContext context(int q) const {
    const Pile& p = piles_[static_cast<std::size_t>(q)];
    const TapSpec& spec = schedule_[static_cast<std::size_t>(p.index)];
    const std::int64_t tap = static_cast<std::int64_t>(p.r) * static_cast<std::int64_t>(schedule_.size()) + p.index;
    return TapContext{scene_, spec, tap, p.index, p.r, loc(q)};
  }

  void sample(int q) {
    for (const auto& a : piles_[static_cast<std::size_t>(q)].analyzers)
      if (a->sample_interval() > 0) a->sample(sys(q).tap_time(loc(q)), sys(q));
  }

  // A pile between taps: a fresh pour if its next leg needs one, then the next tap's launch.
  void launch(int q) {
    Pile& p = piles_[static_cast<std::size_t>(q)];
    if (p.pours < pours_needed_[static_cast<std::size_t>(p.index)]) {
      std::vector<std::unique_ptr<System>> solos;
      for (int k = 0; k < static_cast<int>(piles_.size()); ++k)
        solos.push_back(k == q ? pour(p) : sys(k).extract(loc(k)));
      form_batch(solos);
      checkpoint();
    }
    const TapContext ctx = context(q);
    if (!p.analyzers.empty()) {
      if (!p.settled) p.settled = make_frame(sys(q), loc(q));
      for (const auto& a : p.analyzers) a->before_tap(ctx, *p.settled, sys(q));
      p.settled.reset();
    }
    sys(q).start_tap(loc(q), ctx.spec.amplitude, scene_.omega);
    p.in_tap = true;
    p.below = 0;
    p.s = SettleResult{};
    if (sample_steps_ > 0) sample(q);
  }

  // settle_pile's test for one pile, at its own step count n.
  bool settled_now(int q, std::int64_t n) {
    Pile& p = piles_[static_cast<std::size_t>(q)];
    if (sample_steps_ > 0 && n % sample_steps_ == 0) sample(q);
    if (n % check_steps_ != 0) return false;
    if (sys(q).tap_finished(loc(q))) {
      sys(q).kinetic_energy(loc(q), p.s.ke_trans, p.s.ke_rot);
      p.below = p.s.ke_trans <= threshold_ ? p.below + 1 : 0;
      if (p.below >= scene_.settle.consecutive) {
        p.s.settled = true;
        return true;
      }
    }
    return sys(q).tap_time(loc(q)) >= scene_.settle.max_time;
  }

  void finish_tap(int q) {
    Pile& p = piles_[static_cast<std::size_t>(q)];
    p.in_tap = false;
    p.s.time = sys(q).tap_time(loc(q));
    p.s.steps = sys(q).motion(loc(q)).steps;
    particle_steps_ += p.s.steps * sys(q).pile_size();
    const TapContext ctx = context(q);
    if (!p.s.settled) progress_.note(unsettled_warning(ctx.tap, ctx.spec, scene_, p.s));
    TapRecord rec = tap_record(p.r, ctx.spec, ctx.tap, p.s);
    const bool last = p.index + 1 == static_cast<std::int64_t>(schedule_.size());
    const bool keep_frame = (scene_.frames_every > 0 && p.index % scene_.frames_every == 0) || (last && scene_.frames_last);
    if (!p.analyzers.empty() || keep_frame) {
      p.settled = make_frame(sys(q), loc(q));
      for (const auto& a : p.analyzers) a->after_tap(ctx, *p.settled, rec, *results_);
      if (keep_frame) results_->write_frame(ctx.tap, frame_data(scene_, *p.settled, sys(q).time(loc(q))));
    }
    results_->append_tap(rec);
    ++done_rows_;
    ++p.index;
    p.finished = last;
    p.boundary = sys(q).extract(loc(q))->snapshot();
    const bool due = scene_.checkpoint_every > 0 && (p.index % scene_.checkpoint_every == 0 || last);
    if (due) checkpoint();
    const double wall = std::chrono::duration<double>(Clock::now() - t0_).count();
    progress_.tap(done_rows_, total_taps(), scene_.protocol[ctx.spec.leg].name, ctx.spec.gamma, rec.phi_pile,
                  static_cast<double>(particle_steps_) / std::max(wall, 1e-9),
                  wall / static_cast<double>(std::max<std::int64_t>(1, done_rows_ - resumed_from_)) *
                      static_cast<double>(total_taps() - done_rows_));
  }

  void run_group() {
    const int n = static_cast<int>(piles_.size());
    for (;;) {
      bool any = false;
      for (int q = 0; q < n; ++q) {
        Pile& p = piles_[static_cast<std::size_t>(q)];
        if (!p.finished && !p.in_tap) launch(q);
        any = any || !p.finished;
      }
      if (!any) return;
      // Up to the next check or sample of any pile: each pile's events fall on its own step count.
      std::int64_t k = std::numeric_limits<std::int64_t>::max();
      for (int q = 0; q < n; ++q) {
        if (!piles_[static_cast<std::size_t>(q)].in_tap) continue;
        const std::int64_t m = sys(q).motion(loc(q)).steps;
        k = std::min(k, check_steps_ - m % check_steps_);
        if (sample_steps_ > 0) k = std::min(k, sample_steps_ - m % sample_steps_);
      }
      step_engines(k);
      for (int q = 0; q < n; ++q)
        if (piles_[static_cast<std::size_t>(q)].in_tap && settled_now(q, sys(q).motion(loc(q)).steps)) finish_tap(q);
    }
  }

  // k steps of every engine with a pile in a tap; several engines step side by side on the host
  // threads (--threads; a thread takes a contiguous share of them) and meet only here, at every
  // check or sample of a pile (a thousand steps or so apart). An engine whose piles have all run
  // their schedules rests: nothing of those piles is read again.
  void step_engines(std::int64_t k) {
    const int engines = static_cast<int>(eng_.size());
    if (engines == 1) return eng_[0]->run(k);
    std::vector<char> busy(eng_.size(), 0);
    for (std::size_t q = 0; q < piles_.size(); ++q)
      if (piles_[q].in_tap) busy[static_cast<std::size_t>(eng_of_[q])] = 1;
    side_by_side(engines, omp_get_max_threads(), [&](int e) {
      if (busy[static_cast<std::size_t>(e)]) eng_[static_cast<std::size_t>(e)]->run(k);
    });
  }

  void checkpoint() {
    Checkpoint c;
    std::vector<std::int64_t> pr, pi, pp;
    for (std::size_t q = 0; q < piles_.size(); ++q) {
      const Pile& p = piles_[q];
      const std::string pre = pile_prefix(q);
      for (const auto& [k, v] : p.boundary.reals) c.engine.reals[pre + k] = v;
      for (const auto& [k, v] : p.boundary.ints) c.engine.ints[pre + k] = v;
      pr.push_back(p.r);
      pi.push_back(p.index);
      pp.push_back(p.pours);
    }
    c.ints["batch_group"] = {group_first_, static_cast<std::int64_t>(piles_.size())};
    c.ints["pile_realization"] = pr;
    c.ints["pile_next_index"] = pi;
    c.ints["pile_pours"] = pp;
    c.completed_taps = results_->completed_taps();
    write_checkpoint(dir_, c);
  }

  using Clock = std::chrono::steady_clock;
  Scene scene_;
  RunOptions opt_;
  std::string dir_;
  std::vector<TapSpec> schedule_;
  std::vector<int> pours_needed_;
  Progress progress_;
  std::vector<std::unique_ptr<System>> eng_;  // the group's engines, piles dealt out in runs
  std::vector<int> eng_of_, loc_of_;          // pile q's engine and its index there
  std::vector<Pile> piles_;
  std::optional<ResultsFile> results_;
  int group_first_ = 0;
  bool resumed_ = false;
  std::int64_t check_steps_ = 1, sample_steps_ = 0, particle_steps_ = 0, done_rows_ = 0, resumed_from_ = 0;
  double interval_ = 0, threshold_ = 0;
  Clock::time_point t0_{};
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
  check_engines_option(opt);
  if (opt.batch > 1) {
    BatchRunner runner(scene, opt, opt.out_dir);  // validates options before anything is written
    prepare_run_dir(opt.out_dir, opt.overwrite);
    write_text_atomically(opt.out_dir + "/scene.toml", effective_scene_toml(scene));
    runner.create_results();
    return runner.run();
  }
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
  std::string text, realization, batch;
  {
    h5::File f = h5::open_file(path, false);
    text = h5::read_attr_string(f.get(), "scene");
    if (h5::has_attr(f.get(), "realization_option")) realization = h5::read_attr_string(f.get(), "realization_option");
    if (h5::has_attr(f.get(), "batch")) batch = h5::read_attr_string(f.get(), "batch");
  }
  Scene scene = parse_scene(text, path + ":/scene", {});
  RunOptions o = opt;
  o.out_dir = dir;
  o.realization = realization.empty() ? -1 : std::stoi(realization);
  o.batch = batch.empty() ? 1 : std::stoi(batch);
  check_engines_option(o, true);
  if (o.batch > 1) {
    BatchRunner runner(scene, o, dir);
    runner.resume_from_checkpoint();
    return runner.run();
  }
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
