// The engine's host side: owns every particle and contact buffer (device-resident under offload),
// picks the kernel instance for the scene's features, and advances the state step by step.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "host/material.hpp"
#include "kernels/balance.hpp"
#include "kernels/forces.hpp"
#include "kernels/integrate.hpp"
#include "kernels/neighbor.hpp"
#include "kernels/reduce.hpp"

namespace tapdem {

// Initial grains: positions, radii, ids (velocities optional, zero if empty).
struct GrainSet {
  std::vector<double> x, y, z, radius;
  std::vector<double> vx, vy, vz, wx, wy, wz;
  std::vector<std::int32_t> id;
  std::size_t size() const { return x.size(); }
};

// Prescribed container motion: a half-sine displacement z = A sin(omega tau) for
// 0 <= tau <= pi/omega, at rest (z = 0) otherwise. tau = steps x dt is the tap's own clock, counted
// in steps since the launch, so a pile's motion never depends on the global clock (a batched pile
// moves exactly as it would alone).
struct ContainerMotion {
  double amplitude = 0, omega = 0;
  double t_start = 0;        // the global clock at the launch (informational)
  std::int64_t steps = 0;    // steps since the launch (counts on after the motion has ended)
  bool active = false;
  double z(double tau) const;
  double v(double tau) const;
  bool finished(double tau) const;
};

// The default neighbor skin as a fraction of the largest diameter: of 0.025, 0.05 and 0.1 d, as
// fast as any on a whole tap of the paper's 10,000-grain pile and 1.07-1.12 x 0.1 d's speed on the
// settled pile (docs/performance.md); 0.25 and 0.5 d were slower still.
inline constexpr double kDefaultSkinOfDiameter = 0.05;

struct EngineConfig {
  Material grain, wall;
  bool liggghts_tangential = false;  // Coulomb limit on the spring only (LIGGGHTS 3.8)
  double gravity = 9.81;             // along -z
  double container_radius = 0.012;
  bool side_wall = true;
  bool lid = false;
  double lid_height = 0.6;
  bool moving_walls = true;      // false: the container never moves (scene has no taps)
  double dt = 0;                 // 0: automatic (derive_time_step)
  bool dt_override = false;      // accept a dt above the stability bound
  double v_max = 1.0;            // largest impact speed the scene can produce (m/s)
  double skin = 0;               // 0: kDefaultSkinOfDiameter x the largest diameter
  int reorder_every = 10;        // reorder arrays in cell order every k-th rebuild (0: never)
  int guard_every = 200;         // steps between health checks (0: never)
  double guard_max_overlap = 0.25;  // largest overlap / radius accepted
  double guard_speed_factor = 10;   // grains faster than this x v_max are unphysical
  bool tally = false;               // per-grain energy ledger
  bool use_device = true;           // run on the GPU when the build and the machine have one
  int initial_stride = 16;          // neighbor slots per grain (grows on overflow)
  int parallel_min_grains = 2000;   // fewer grains: host loops run on one thread
  bool balance_threads = true;      // the force kernel's thread ranges follow their busy times
};

struct EngineStats {
  std::int64_t steps = 0, rebuilds = 0, reorders = 0, overflows = 0;
};

// One pile, or a batched ensemble of piles: independent containers (same scene) stepped by the same
// kernel launches, each with its own tap phase. Pile q holds ids [q N, (q+1) N) for N grains per
// pile; its trajectory is bitwise the one it would have alone (tests/host/test_batch.cpp).
class System {
 public:
  System(const EngineConfig& cfg, const GrainSet& grains);
  System(const EngineConfig& cfg, const std::vector<GrainSet>& piles);
  // A batch of already-running single piles (same scene), each continuing exactly as it would alone.
  static std::unique_ptr<System> batch(const std::vector<System*>& solos);
  // Pile `pile` as a single-pile engine that continues exactly as it would in the batch.
  std::unique_ptr<System> extract(int pile);
  ~System();
  System(const System&) = delete;
  System& operator=(const System&) = delete;

  void step() { advance(false); }
  // n steps; within them each step's kernel also takes the next one's first half (SecondHalf::next),
  // bit for bit what n step() calls give.
  void run(std::int64_t n) {
    for (std::int64_t k = 0; k < n; ++k) advance(k + 1 < n);
  }
  // Host-thread policy for this engine's loops (set at each public entry: engines may coexist).
  void enter() const { g_host_parallel = n_ >= cfg_.parallel_min_grains; }

  // Container motion from the current step on (a tap), and its state; without a pile argument,
  // every pile (or pile 0 for the queries).
  void start_tap(double amplitude, double omega);
  void start_tap(int pile, double amplitude, double omega);
  bool tap_finished() const;
  bool tap_finished(int pile) const { return !motions_[pile].active; }
  const ContainerMotion& motion(int pile = 0) const { return motions_[pile]; }
  double tap_time(int pile = 0) const { return static_cast<double>(motions_[pile].steps) * dt_; }
  double container_z(int pile = 0) const { return box_.z_floor[pile]; }
  double container_vz(int pile = 0) const { return box_.vz[pile]; }
  int piles() const { return piles_; }
  double skin() const { return skin_; }
  // Bytes of every buffer the engine holds (host copies; the device holds the same again).
  std::size_t buffer_bytes() const;
  // Pairs in the compact list (neighbors within the skin, each counted once).
  index_t pair_count() const { return npairs_; }
  // Pairs in contact at the last force evaluation (twice this over N is the mean coordination
  // number); -1 where the build does not count them (offload).
  std::int64_t contact_count() const;
  // Whether the next force call is a sparse one (under a fifth of the last call's listed pairs
  // touched, as in a pile in flight): it then skips the pair sums of grains with no contact.
  bool sparse_forces() const { return sparse_forces(contact_count()); }
  bool sparse_forces(std::int64_t touching) const;  // the same for a given count
  index_t pile_size() const { return n_ / piles_; }

  double time() const { return t0_ + static_cast<double>(step_in_epoch_) * dt_; }
  // Pile `pile`'s own clock: a batch's piles were poured apart, so each keeps the time it came with.
  double time(int pile) const {
    return (pile_t0_.empty() ? t0_ : pile_t0_[static_cast<std::size_t>(pile)]) +
           static_cast<double>(step_in_epoch_) * dt_;
  }
  double dt() const { return dt_; }
  // A new step from now on (the pour's fast falls need a smaller one than the taps); the clock is
  // rebased so time() stays continuous.
  void set_time_step(double dt);
  // Below this many grains the host loops run on the calling thread alone (EngineConfig); a huge
  // value keeps an engine on the one thread that steps it, as for engines stepped side by side.
  void set_parallel_min_grains(int grains) { cfg_.parallel_min_grains = grains; }
  const TimeStep& time_step() const { return ts_; }
  const Features& features() const { return feat_; }
  const EngineConfig& config() const { return cfg_; }
  const EngineStats& stats() const { return stats_; }
  // Where each host thread's grains begin in the force kernel, and n (empty: the even split).
  const std::vector<index_t>& thread_split() const { return split_; }
  index_t size() const { return n_; }
  index_t stride() const { return stride_[cur_]; }
  bool on_device() const { return on_device_; }

  // Reductions (deterministic for any thread count, memory order and batch): the whole system,
  // or one pile.
  void kinetic_energy(double& trans, double& rot);
  void kinetic_energy(int pile, double& trans, double& rot);
  // Per-label sums (see label_energies in kernels/reduce.hpp); labels set by set_labels. Labels
  // are per pile: with a pile argument, label_by_id is indexed by the id within that pile.
  void set_labels(const std::vector<std::int32_t>& label_by_id, int n_labels);
  void set_labels(int pile, const std::vector<std::int32_t>& label_by_id, int n_labels);
  std::vector<double> label_energies(double z_ref);
  std::vector<double> label_energies(int pile, double z_ref);
  int n_labels() const { return n_labels_; }

  // Copies the state to the host arrays (a no-op without a device) and gives read access.
  void sync_to_host();
  const std::vector<real>& x() const { return x_; }
  const std::vector<real>& y() const { return y_; }
  const std::vector<real>& z() const { return z_; }
  // A position axis (0 x, 1 y, 2 z) to the precision the engine keeps it, in memory order: in float
  // builds the float position plus its rounding remainder (kKeepRemainders), else the position.
  std::vector<double> exact_position(int axis) const;
  const std::vector<real>& vx() const { return vx_; }
  const std::vector<real>& vy() const { return vy_; }
  const std::vector<real>& vz() const { return vz_; }
  const std::vector<real>& wx() const { return wx_; }
  const std::vector<real>& wy() const { return wy_; }
  const std::vector<real>& wz() const { return wz_; }
  const std::vector<real>& fx() const { return fx_; }
  const std::vector<real>& fy() const { return fy_; }
  const std::vector<real>& fz() const { return fz_; }
  const std::vector<real>& radius() const { return radius_; }
  const std::vector<real>& inv_mass() const { return inv_mass_; }
  const std::vector<real>& inv_inertia() const { return inv_inertia_; }
  const std::vector<std::int32_t>& id() const { return id_; }
  const std::vector<std::int32_t>& pile_of() const { return pile_; }
  const std::vector<std::int32_t>& index_of_id() const { return order_; }
  const std::vector<double>& work_contact() const { return work_contact_; }
  const std::vector<double>& work_wall() const { return work_wall_; }

  // Number of grain-grain contacts with positive overlap (each pair counted once), on the host copy.
  std::int64_t count_contacts();
  // Neighbor rows on the host copy, for tests: partner ids of grain i.
  std::vector<std::int32_t> neighbor_ids(index_t i);
  // Every buffer and counter that determines the future of the run, for exact checkpoints.
  struct Snapshot {
    std::map<std::string, std::vector<double>> reals;
    std::map<std::string, std::vector<std::int64_t>> ints;
  };
  Snapshot snapshot();
  void restore(const Snapshot& s);

  void force_rebuild() { rebuild(); }
  void compute_forces();  // contact forces for the current state (the step's middle part)
  // Contact forces, then the second half step with these parameters (a step's second part).
  void forces_and_kick(const IntegrateParams& prm);
  void check_now();  // health checks, throwing RuntimeFailure

 private:
  void allocate();
  void map_to_device();
  void unmap_from_device();
  void push_to_device();
  void derive_masses();  // inverse masses and moments of inertia from radius_
  void copy_grain_state(index_t i, const System& src, index_t id_delta);
  void rebuild();
  void reorder();
  void update_container();
  void refresh_order();
  ParticleView pview();
  NeighborView nview(int which);
  WallHistoryView wview();
  PairView pairview();
  PairView force_pairview(std::int64_t touching);  // pairview() plus a sparse step's grain marks
  // Links the crossing pairs (PairView::cross) for the threads' ranges split[0..threads], once per
  // list and split; nullptr: unlinks them.
  void sync_cross(const index_t* split, int threads);
  // forces_and_kick with the last call's contact count and, for a step, the fused first half.
  void forces_and_kick(const IntegrateParams& prm, std::int64_t touching, FirstHalf* first,
                       FirstHalf* next = nullptr);
  // One step; with ahead, its kernel takes the next step's first half as well.
  void advance(bool ahead);
  // The last step took this step's first half (SecondHalf::next), and how far the grains have
  // moved since the list was built with it.
  bool ahead_ = false;
  real ahead_moved2_ = 0;
  void balance_threads();  // after a force call: every so often, moves the threads' cuts
  // The piles for the threads' cuts (balance.hpp): equal, and pile by pile, as the constructor
  // lays them out and the cell order (pile-major keys) keeps them.
  PileLayout pile_layout() const { return {pile_size(), piles_}; }
  void link_pair_scratch();
  // WallHistoryView::side_near from the reference positions and the histories: after every list
  // build, and wherever those are set from outside (restore, batch, extract).
  void refresh_side_near();
  void flush_pair_history();
  TallyView tview();
  template <class F>
  void for_each_grain_buffer(F&& f);
  template <class F>
  void for_each_named_real(F&& f);
  template <class F>
  void for_each_named_index(F&& f);

  EngineConfig cfg_;
  Features feat_;
  ForceParams fprm_;
  IntegrateParams iprm_;
  TimeStep ts_;
  double dt_ = 0, t0_ = 0;
  std::vector<double> pile_t0_;  // each pile's t0_ in a batch (empty: all t0_)
  std::int64_t step_in_epoch_ = 0;
  index_t n_ = 0, stride_[2] = {0, 0};
  real skin_ = 0, cutoff_ = 0, r_max_ = 0, r_min_ = 0;
  index_t max_cells_ = 0;
  bool on_device_ = false, mapped_ = false;
  int piles_ = 1;
  ContainerState box_;
  std::vector<ContainerMotion> motions_;
  EngineStats stats_;
  CellGrid grid_;
  int cur_ = 0;  // which neighbor buffer is current
  int n_labels_ = 0;

  std::vector<real> x_, y_, z_, vx_, vy_, vz_, wx_, wy_, wz_, fx_, fy_, fz_, tx_, ty_, tz_;
  std::vector<real> radius_, inv_mass_, inv_inertia_, x0_, y0_, z0_;
  std::vector<real> xr_, yr_, zr_;  // float builds: the positions' rounding remainders (ParticleView::xr)
  std::vector<std::int32_t> id_, label_, pile_, order_;
  std::vector<real> wall_xi_x_, wall_xi_y_, wall_xi_z_, fwall_z_;
  std::vector<double> work_contact_, work_wall_, power_contact_, power_wall_;
  std::vector<index_t> nl_count_[2], nl_index_[2], nl_pid_[2];
  std::vector<real> nl_xi_x_[2], nl_xi_y_[2], nl_xi_z_[2];
  // Per-slot scratch of the current list's pair forces (see PairView).
  std::vector<index_t> pair_lower_, pair_offset_, pair_index_, pair_first_, pair_second_, pair_slot_;
  index_t npairs_ = 0;
  std::vector<real> pair_res_;  // PairView::res, 64-byte aligned from pack_aligned on
  std::vector<real> pair_xi_x_, pair_xi_y_, pair_xi_z_;
  std::vector<real> pack_;  // PairView::pack (with 64 bytes of slack for its alignment)
  index_t pack_rows_ = 0, pack_reach_ = -1;
  std::vector<index_t> contacts_;  // PairView::contacts, one per host thread
  std::vector<index_t> side_near_;  // WallHistoryView::side_near (host data only)
  index_t side_near_n_ = -1;        // -1: no list, the kernel tests every grain
  // The host threads' ranges in the force kernel (PairView::split), and their busy seconds
  // (PairView::busy) over the last busy_calls_ calls, which balance_threads() weighs.
  std::vector<index_t> split_;
  std::vector<double> busy_;
  int busy_calls_ = 0;
  // PairView::cross for the split of cross_split_ (empty: none linked, every slot at its pair).
  std::vector<index_t> cross_, cross_slot_, cross_split_;
  index_t ncross_ = 0;
  std::vector<unsigned char> hot_;  // PairView::hot (vector instances only)
  std::vector<unsigned char> live_;  // PairView::live (with hot_)
  bool live_known_ = false;          // PairView::live_known for the next call
  std::vector<index_t> cell_key_, cell_count_, cell_start_, cell_sorted_;
  std::vector<index_t> scan_partial_;  // the cell and pair scans' chunk sums (reduce.hpp)
  std::vector<real> scratch_real_;
  std::vector<index_t> scratch_index_;
  std::vector<double> scratch_double_, reduce_partial_, label_partial_;
};

}  // namespace tapdem
