// Parameter sweeps: a sweep file (base scene, fixed overrides, axes) expanded into seeded runs, the
// sweep directory that records the plan, one run executed or resumed, the aggregate and its cost.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "host/scene.hpp"

namespace tapdem {

inline constexpr const char* kSweepPlanFormat = "tapdem-sweep-plan";
inline constexpr const char* kSweepAggregateFormat = "tapdem-sweep-aggregate";
inline constexpr std::int64_t kSweepFormatVersion = 1;
// The particle-steps per second that the performance work aims at on one H100: a target, not a
// measurement (docs/performance.md, docs/cluster.md).
inline constexpr double kH100TargetRate = 2e9;
// No sweep may expand into more runs than this (a typo in an axis, not a study).
inline constexpr std::int64_t kMaxSweepRuns = 1'000'000;
// Exit status of `tapdem sweep exec` when another process holds the run's lock.
inline constexpr int kExitBusy = 75;

// One axis: a scene key with its values, or a named-variant axis whose values are sets of
// overrides (`[variants.NAME]`).
struct SweepAxis {
  std::string key;
  bool variant = false;
  std::vector<std::string> labels;                  // value as TOML, or the variant's name
  std::vector<std::vector<std::string>> overrides;  // per value: KEY=VALUE, in order
  std::vector<int> lines;                           // per value: line in the sweep file
};

struct SweepPoint {
  int index = 0;
  std::string dir;                     // "p0000", relative to the sweep directory
  std::string label;                   // "grains.material.friction=0.1, protocol=slow"
  std::vector<std::string> values;     // per axis, as in SweepAxis::labels
  std::vector<std::string> overrides;  // applied to the base scene, in order (run.seed last)
  std::uint64_t seed = 0;              // run.seed of the point
  int realizations = 1;
  double dt = 0;                       // s, the time step the cost estimate uses
  double particle_steps = 0;           // estimate_cost of the point, all realizations
  std::string scene_toml;              // effective scene (what every run of the point gets)
  std::string scene_digest;            // FNV-1a 64 of scene_toml, hex
  Scene scene;                         // parsed (load_sweep only; read_sweep_dir leaves it empty)
  std::int64_t taps = 0;               // scheduled taps per realization
};

// One run is one realization of one point (RunOptions::realization): the unit of work handed to
// whichever worker is free, resumed on its own and aggregated by (seed, realization).
struct SweepRun {
  int index = 0, point = 0, realization = 0;
  std::string dir;            // "p0000/r0000", relative to the sweep directory
  double particle_steps = 0;  // estimated
};

struct SweepPlan {
  std::string name, description;
  std::string base_scene;   // as the sweep file writes it (relative to the sweep file)
  std::string sweep_text;   // the sweep file, verbatim
  std::string sweep_digest;  // FNV-1a 64 of sweep_text, hex
  bool shared_seeds = false;
  std::uint64_t base_seed = 0;
  std::vector<SweepAxis> axes;
  std::vector<SweepPoint> points;
  std::vector<SweepRun> runs;
  double particle_steps = 0;  // total estimate
  std::string plan_toml;      // the recorded plan (plan.toml): deterministic for the same inputs
};

// Reads and expands a sweep file, loading and validating every point's scene. InputError
// ("FILE:LINE: KEY = VALUE: RULE") for any bad key or value, on any axis, before anything runs.
SweepPlan load_sweep(const std::string& path);
// `base_dir` resolves the base scene path; `source_name` is used in messages.
SweepPlan parse_sweep(std::string_view text, const std::string& source_name, const std::string& base_dir);

// What `tapdem sweep plan` prints: plan.toml followed by a readable table and the totals.
std::string sweep_plan_report(const SweepPlan& plan);

// The sweep directory. `record_sweep_dir` creates DIR/sweep.toml, plan.toml, pNNNN/scene.toml
// (never replacing a file; concurrent callers agree) or checks that DIR was made from the same
// sweep file and expands to the same plan (InputError otherwise).
void record_sweep_dir(const SweepPlan& plan, const std::string& dir);
// The plan recorded in DIR (from plan.toml and the point scenes); InputError if DIR is not one.
SweepPlan read_sweep_dir(const std::string& dir);
std::string run_dir_path(const std::string& dir, const SweepRun& run);

enum class RunState { absent, restart, resumable, complete };
struct RunProgress {
  RunState state = RunState::absent;
  std::int64_t completed_taps = 0, total_taps = 0;
};
// absent: nothing written; restart: written but nothing durable (no checkpoint), started over;
// resumable: a checkpoint to continue from; complete: every scheduled tap recorded.
RunProgress run_progress(const SweepPlan& plan, const std::string& dir, int run);

// One attempt at one run, as DIR/status/run-NNNN.toml records it (one [[attempt]] per attempt).
struct RunAttempt {
  int run = -1, code = 0;
  std::string how;      // "fresh", "resumed", "restarted", "complete"
  std::string message;  // the error, if code != 0
  std::int64_t taps_before = 0, taps_after = 0;
  double wall_s = 0;            // of this attempt
  double particle_steps = 0;    // done by this attempt (grains x steps, pours included)
  double start_unix = 0, end_unix = 0;  // s since the epoch
  int threads = 0, rank = 0;
  std::string host;
};

struct ExecOptions {
  int threads = 0;    // 0: OpenMP default
  int rank = 0;       // for the record
  int progress = 1;   // RunOptions::progress
};
// Runs, resumes or restarts run `run` into its run directory under DIR, holding DIR/status/
// run-NNNN.lock meanwhile (code kExitBusy if another process holds it), and appends the attempt to
// its status file. Errors of the run itself are returned in the attempt, not thrown.
RunAttempt execute_run(const SweepPlan& plan, const std::string& dir, int run, const ExecOptions& opt);
std::vector<RunAttempt> read_run_status(const std::string& dir, int run);
std::string status_path(const std::string& dir, int run);
std::string log_path(const std::string& dir, int run);

// "3,5,7-9" -> {3, 5, 7, 8, 9}; InputError for anything outside [0, n_runs).
std::vector<int> parse_run_list(const std::string& text, int n_runs, const std::string& option);

// Throughput of a set of attempts, and what it means for the paper's data set.
struct Throughput {
  double wall_s = 0;          // of the sweep (one invocation, or the span of the attempts)
  double particle_steps = 0;  // measured, all attempts
  double estimated_particle_steps = 0;  // estimate_cost of the same runs
  std::vector<double> run_rates;        // particle-steps/s of each run
  int runs = 0;
  std::string wall_what;  // how wall_s was measured
};
Throughput throughput_of(const SweepPlan& plan, const std::vector<RunAttempt>& attempts, double wall_s,
                         const std::string& wall_what);
// Wall time, particle-steps/s per run and in total, and the paper's data set (`paper`, its
// estimate_cost) on this machine at the measured rate, on an H100 at kH100TargetRate and on K nodes.
std::string throughput_summary(const Throughput& t, const Scene& paper);
double scene_time_step(const Scene& s);  // s: engine.dt, or the automatic step as `tapdem check`

struct AggregateOptions {
  bool partial = false;  // aggregate finished runs of an unfinished sweep
  bool quiet = false;
};
struct AggregateResult {
  std::string path;                       // DIR/aggregate.h5
  std::vector<std::string> point_files;   // DIR/pNNNN/analysis.h5
  std::vector<RunAttempt> attempts;       // every recorded attempt, for the throughput summary
  std::vector<std::string> warnings;
};
// Per point, the analysis of all its realizations (DIR/pNNNN/analysis.h5, summary.csv, summary.md,
// exactly what `tapdem analyze` writes for those run directories), and DIR/aggregate.h5 holding
// every point's analysis under /points/pNNNN with run paths relative to DIR, so the same sweep gives
// the same bytes wherever it ran. Layout: docs/cluster.md.
AggregateResult aggregate_sweep(const std::string& dir, const AggregateOptions& opt);

struct SlurmOptions {
  std::string sweep_path, out_dir, tapdem;  // absolute paths written into the script
  int per_task = 1;      // runs per array element
  int threads = 1;       // --cpus-per-task
  double rate = 0;       // particle-steps/s per element assumed for --time; 0: a default
  std::string time;      // explicit --time, else from the estimate
  std::string partition, account;
  int max_parallel = 0;  // %N on --array; 0: none
};
std::string slurm_script(const SweepPlan& plan, const SlurmOptions& opt);

}  // namespace tapdem
