// Engine host side (see system.hpp): buffers, device residency, rebuild/reorder policy, stepping.
#include "system.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <unordered_map>

#include "host/errors.hpp"
#include "kernels/balance.hpp"

namespace tapdem {

// ---- device residency ------------------------------------------------------------------------
namespace {
template <class T>
void dev_enter(std::vector<T>& v) {
#if TAPDEM_OFFLOAD
  if (v.empty()) return;
  T* p = v.data();
  const std::size_t n = v.size();
#pragma omp target enter data map(to: p[0:n])
#else
  (void)v;
#endif
}
template <class T>
void dev_exit(std::vector<T>& v) {
#if TAPDEM_OFFLOAD
  if (v.empty()) return;
  T* p = v.data();
  const std::size_t n = v.size();
#pragma omp target exit data map(release: p[0:n])
#else
  (void)v;
#endif
}
template <class T>
void dev_to_host(std::vector<T>& v) {
#if TAPDEM_OFFLOAD
  if (v.empty()) return;
  T* p = v.data();
  const std::size_t n = v.size();
#pragma omp target update from(p[0:n])
#else
  (void)v;
#endif
}
template <class T>
void dev_to_device(std::vector<T>& v) {
#if TAPDEM_OFFLOAD
  if (v.empty()) return;
  T* p = v.data();
  const std::size_t n = v.size();
#pragma omp target update to(p[0:n])
#else
  (void)v;
#endif
}
}  // namespace

// ---- container motion --------------------------------------------------------------------------
double ContainerMotion::z(double tau) const {
  if (!active || tau <= 0 || tau >= kPi / omega) return 0;
  return amplitude * std::sin(omega * tau);
}
double ContainerMotion::v(double tau) const {
  if (!active || tau < 0 || tau > kPi / omega) return 0;
  return amplitude * omega * std::cos(omega * tau);
}
bool ContainerMotion::finished(double tau) const { return tau >= kPi / omega; }

// ---- construction ------------------------------------------------------------------------------
System::System(const EngineConfig& cfg, const GrainSet& g) : System(cfg, std::vector<GrainSet>{g}) {}

namespace {
// What rounding an exact position to the float `pos` left over (float builds): the two add back
// to it, so a double pile goes on from its exact positions and a snapshot restores the same bits.
real remainder_of(double exact, real pos) { return static_cast<real>(exact - static_cast<double>(pos)); }

// The piles of a batch side by side, ids offset so pile q holds [q N, (q+1) N).
GrainSet concatenate(const std::vector<GrainSet>& piles) {
  if (piles.empty()) throw InputError("run.batch = 0: a batch needs at least one pile");
  if (piles.size() > static_cast<std::size_t>(kMaxPiles))
    throw InputError("run.batch = " + std::to_string(piles.size()) + ": must be <= " +
                     std::to_string(kMaxPiles) + " piles per batch");
  if (piles.size() == 1) return piles[0];
  const std::size_t per = piles[0].size();
  GrainSet all;
  for (std::size_t q = 0; q < piles.size(); ++q) {
    const GrainSet& g = piles[q];
    if (g.size() != per)
      throw InputError("batch: pile " + std::to_string(q) + " has " + std::to_string(g.size()) +
                       " grains, pile 0 has " + std::to_string(per) + ": piles of a batch must be equal");
    auto append = [&](std::vector<double>& dst, const std::vector<double>& src) {
      if (src.empty()) dst.insert(dst.end(), per, 0.0);
      else dst.insert(dst.end(), src.begin(), src.end());
    };
    append(all.x, g.x); append(all.y, g.y); append(all.z, g.z); append(all.radius, g.radius);
    append(all.vx, g.vx); append(all.vy, g.vy); append(all.vz, g.vz);
    append(all.wx, g.wx); append(all.wy, g.wy); append(all.wz, g.wz);
    for (std::size_t i = 0; i < per; ++i)
      all.id.push_back(static_cast<std::int32_t>(q * per + (g.id.empty() ? i : static_cast<std::size_t>(g.id[i]))));
  }
  return all;
}
}  // namespace

System::System(const EngineConfig& cfg, const std::vector<GrainSet>& piles) : cfg_(cfg) {
  validate_material(cfg.grain, "grains.");
  validate_material(cfg.wall, "container.wall.");
  const GrainSet g = concatenate(piles);
  piles_ = static_cast<int>(piles.size());
  n_ = static_cast<index_t>(g.size());
  if (n_ <= 0) throw InputError("grains.count = 0: must be >= 1");
  if (!(cfg.container_radius > 0))
    throw InputError("container.diameter = " + format_value(2 * cfg.container_radius) +
                     ": must be > 0 (m)");
  r_min_ = static_cast<real>(*std::min_element(g.radius.begin(), g.radius.end()));
  r_max_ = static_cast<real>(*std::max_element(g.radius.begin(), g.radius.end()));
  if (!(r_min_ > 0)) throw InputError("grains.diameters: every diameter must be > 0 (m)");

  feat_.tangential = cfg.grain.friction == 0 && cfg.wall.friction == 0
                         ? TangentialMode::none
                         : (cfg.liggghts_tangential ? TangentialMode::liggghts
                                                    : TangentialMode::capped);
  feat_.polydisperse = r_min_ != r_max_;
  feat_.moving_walls = cfg.moving_walls;
  feat_.tally = cfg.tally;

  ts_ = derive_time_step(r_min_, r_max_, cfg.grain, cfg.wall, cfg.v_max);
  if (cfg.dt > 0) {
    check_user_time_step(cfg.dt, ts_, cfg.dt_override, "engine.dt");
    dt_ = cfg.dt;
  } else {
    dt_ = ts_.dt;
  }
  skin_ = static_cast<real>(cfg.skin > 0 ? cfg.skin : kDefaultSkinOfDiameter * 2 * r_max_);
  cutoff_ = 2 * r_max_ + skin_;

  fprm_.grain = pair_params(cfg.grain, cfg.grain, cfg.grain.restitution, cfg.grain.friction);
  fprm_.wall = pair_params(cfg.grain, cfg.wall, cfg.wall.restitution, cfg.wall.friction);
  fprm_.dt = static_cast<real>(dt_);
  fprm_.mono_radius = r_max_;
  fprm_.mono_mass = static_cast<real>(sphere_mass(r_max_, cfg.grain.density));
  iprm_.dt = static_cast<real>(dt_);
  iprm_.gz = static_cast<real>(-cfg.gravity);
  iprm_.rotation = feat_.tangential != TangentialMode::none;

  box_.radius = static_cast<real>(cfg.container_radius);
  box_.has_side = cfg.side_wall;
  box_.has_lid = cfg.lid;
  box_.piles = piles_;
  motions_.assign(static_cast<std::size_t>(piles_), ContainerMotion{});

  stride_[0] = stride_[1] = std::max(8, cfg.initial_stride);
  allocate();
  auto opt = [](const std::vector<double>& v, std::size_t i) { return v.empty() ? 0.0 : v[i]; };
  for (index_t i = 0; i < n_; ++i) {
    x_[i] = static_cast<real>(g.x[i]);
    y_[i] = static_cast<real>(g.y[i]);
    z_[i] = static_cast<real>(g.z[i]);
    if constexpr (kKeepRemainders) {
      // What the float position could not hold: a double pile (a pour from another build, a
      // batch's solos) goes on from its exact positions.
      xr_[i] = remainder_of(g.x[i], x_[i]);
      yr_[i] = remainder_of(g.y[i], y_[i]);
      zr_[i] = remainder_of(g.z[i], z_[i]);
    }
    vx_[i] = static_cast<real>(opt(g.vx, i));
    vy_[i] = static_cast<real>(opt(g.vy, i));
    vz_[i] = static_cast<real>(opt(g.vz, i));
    wx_[i] = static_cast<real>(opt(g.wx, i));
    wy_[i] = static_cast<real>(opt(g.wy, i));
    wz_[i] = static_cast<real>(opt(g.wz, i));
    radius_[i] = static_cast<real>(g.radius[i]);
    id_[i] = g.id.empty() ? i : g.id[i];
    pile_[i] = i / (n_ / piles_);
    label_[i] = -1;
  }
  derive_masses();
  on_device_ = false;
#if TAPDEM_OFFLOAD
  on_device_ = cfg.use_device && omp_get_num_devices() > 0;
#endif
  if (on_device_) map_to_device();
  enter();
  refresh_order();
  update_container();
  rebuild();
  if (feat_.tally) {
    // Seed the trapezoid rule with the powers at t0 (a zero-length second half step).
    IntegrateParams zero = iprm_;
    zero.dt = 0;
    forces_and_kick(zero);
  } else {
    compute_forces();
  }
}

System::~System() {
  if (mapped_) unmap_from_device();
}

template <class F>
void System::for_each_grain_buffer(F&& f) {
  for (auto* v : {&x_, &y_, &z_, &vx_, &vy_, &vz_, &wx_, &wy_, &wz_, &fx_, &fy_, &fz_, &tx_,
                  &ty_, &tz_, &radius_, &inv_mass_, &inv_inertia_, &x0_, &y0_, &z0_, &fwall_z_})
    f(*v);
  if constexpr (kKeepRemainders)
    for (auto* v : {&xr_, &yr_, &zr_}) f(*v);
}

std::vector<double> System::exact_position(int axis) const {
  const std::vector<real>& v = axis == 0 ? x_ : axis == 1 ? y_ : z_;
  std::vector<double> out(v.begin(), v.begin() + n_);
  if constexpr (kKeepRemainders) {
    const std::vector<real>& r = axis == 0 ? xr_ : axis == 1 ? yr_ : zr_;
    for (index_t i = 0; i < n_; ++i) out[i] += static_cast<double>(r[i]);
  }
  return out;
}

void System::allocate() {
  const std::size_t n = static_cast<std::size_t>(n_);
  for_each_grain_buffer([n](std::vector<real>& v) { v.assign(n, real(0)); });
  id_.assign(n, 0);
  label_.assign(n, -1);
  pile_.assign(n, 0);
  order_.assign(n, 0);
  const bool hist = feat_.tangential != TangentialMode::none;
  const std::size_t nw = hist ? kNumWalls * n : 0;
  wall_xi_x_.assign(nw, 0);
  wall_xi_y_.assign(nw, 0);
  wall_xi_z_.assign(nw, 0);
  const std::size_t nt = feat_.tally ? n : 0;
  work_contact_.assign(nt, 0);
  work_wall_.assign(nt, 0);
  power_contact_.assign(nt, 0);
  power_wall_.assign(nt, 0);
  for (int b = 0; b < 2; ++b) {
    const std::size_t slots = n * static_cast<std::size_t>(stride_[b]);
    nl_count_[b].assign(n, 0);
    nl_index_[b].assign(slots, 0);
    nl_pid_[b].assign(slots, 0);
    nl_xi_x_[b].assign(hist ? slots : 0, 0);
    nl_xi_y_[b].assign(hist ? slots : 0, 0);
    nl_xi_z_[b].assign(hist ? slots : 0, 0);
  }
  // Cells: a dense pile has about one grain per cell; four per grain covers a loose pour.
  max_cells_ = std::max<index_t>(64, 4 * n_ + 64);
  cell_key_.assign(n, 0);
  cell_count_.assign(max_cells_, 0);
  cell_start_.assign(max_cells_ + 1, 0);
  cell_sorted_.assign(n + kSortedPad, 0);
  scan_partial_.assign(static_cast<std::size_t>(scan_partials(std::max(max_cells_, n_))), 0);
  scratch_real_.assign(n * static_cast<std::size_t>(std::max(stride_[0], stride_[1])), 0);
  scratch_index_.assign(scratch_real_.size(), 0);
  scratch_double_.assign(n, 0);
  reduce_partial_.assign(2 * static_cast<std::size_t>(reduce_partials(n_, piles_)), 0);
}

void System::map_to_device() {
  for_each_grain_buffer([](std::vector<real>& v) { dev_enter(v); });
  for (auto* v : {&id_, &label_, &pile_, &order_}) dev_enter(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_, &scratch_real_}) dev_enter(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_, &scratch_double_,
                  &reduce_partial_, &label_partial_})
    dev_enter(*v);
  for (auto* v : {&cell_key_, &cell_count_, &cell_start_, &cell_sorted_, &scratch_index_, &scan_partial_})
    dev_enter(*v);
  for (int b = 0; b < 2; ++b) {
    for (auto* v : {&nl_count_[b], &nl_index_[b], &nl_pid_[b]}) dev_enter(*v);
    for (auto* v : {&nl_xi_x_[b], &nl_xi_y_[b], &nl_xi_z_[b]}) dev_enter(*v);
  }
  for (auto* v : {&pair_lower_, &pair_offset_, &pair_index_, &pair_first_, &pair_second_, &pair_slot_})
    dev_enter(*v);
  dev_enter(pair_res_);
  for (auto* v : {&pair_xi_x_, &pair_xi_y_, &pair_xi_z_}) dev_enter(*v);
  mapped_ = true;
}

void System::unmap_from_device() {
  for_each_grain_buffer([](std::vector<real>& v) { dev_exit(v); });
  for (auto* v : {&id_, &label_, &pile_, &order_}) dev_exit(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_, &scratch_real_}) dev_exit(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_, &scratch_double_,
                  &reduce_partial_, &label_partial_})
    dev_exit(*v);
  for (auto* v : {&cell_key_, &cell_count_, &cell_start_, &cell_sorted_, &scratch_index_, &scan_partial_})
    dev_exit(*v);
  for (int b = 0; b < 2; ++b) {
    for (auto* v : {&nl_count_[b], &nl_index_[b], &nl_pid_[b]}) dev_exit(*v);
    for (auto* v : {&nl_xi_x_[b], &nl_xi_y_[b], &nl_xi_z_[b]}) dev_exit(*v);
  }
  for (auto* v : {&pair_lower_, &pair_offset_, &pair_index_, &pair_first_, &pair_second_, &pair_slot_})
    dev_exit(*v);
  dev_exit(pair_res_);
  for (auto* v : {&pair_xi_x_, &pair_xi_y_, &pair_xi_z_}) dev_exit(*v);
  mapped_ = false;
}

void System::sync_to_host() {
  flush_pair_history();
  if (!mapped_) return;
  for_each_grain_buffer([](std::vector<real>& v) { dev_to_host(v); });
  for (auto* v : {&id_, &label_, &pile_, &order_}) dev_to_host(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_}) dev_to_host(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_}) dev_to_host(*v);
  for (auto* v : {&nl_count_[cur_], &nl_index_[cur_], &nl_pid_[cur_]}) dev_to_host(*v);
  for (auto* v : {&nl_xi_x_[cur_], &nl_xi_y_[cur_], &nl_xi_z_[cur_]}) dev_to_host(*v);
}

void System::push_to_device() {
  if (mapped_) {
    for_each_grain_buffer([](std::vector<real>& v) { dev_to_device(v); });
    for (auto* v : {&id_, &label_, &pile_, &order_}) dev_to_device(*v);
    for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_}) dev_to_device(*v);
    for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_}) dev_to_device(*v);
    for (auto* v : {&nl_count_[cur_], &nl_index_[cur_], &nl_pid_[cur_]}) dev_to_device(*v);
    for (auto* v : {&nl_xi_x_[cur_], &nl_xi_y_[cur_], &nl_xi_z_[cur_]}) dev_to_device(*v);
  }
  // The host may have rewritten the slots' histories: the pairs take them up again, so a pair
  // out of contact need no longer hold a zero one (PairView::live).
  if (!pair_xi_x_.empty()) pair_history_from_slots(nview(cur_), pairview(), on_device_);
  live_known_ = false;
}

// The pairs hold the current histories between rebuilds; the slots get them back for a rebuild or
// any host read (the pairs keep them too, so this may run at any time).
void System::flush_pair_history() {
  if (pair_xi_x_.empty() || npairs_ == 0) return;
  enter();
  pair_history_to_slots(nview(cur_), pairview(), on_device_);
}

std::size_t System::buffer_bytes() const {
  std::size_t b = 0;
  auto add = [&b](const auto& v) { b += v.capacity() * sizeof(v[0]); };
  for (const auto* v : {&x_, &y_, &z_, &vx_, &vy_, &vz_, &wx_, &wy_, &wz_, &fx_, &fy_, &fz_, &tx_, &ty_, &tz_,
                        &radius_, &inv_mass_, &inv_inertia_, &x0_, &y0_, &z0_, &xr_, &yr_, &zr_,
                        &wall_xi_x_, &wall_xi_y_, &wall_xi_z_, &fwall_z_, &scratch_real_, &pair_res_,
                        &pair_xi_x_, &pair_xi_y_, &pair_xi_z_, &pack_})
    add(*v);
  for (const auto* v : {&id_, &label_, &pile_, &order_, &cell_key_, &cell_count_, &cell_start_, &cell_sorted_,
                        &scratch_index_, &scan_partial_, &pair_lower_, &pair_offset_, &pair_index_, &pair_first_,
                        &pair_second_, &pair_slot_})
    add(*v);
  add(side_near_);
  add(cross_);
  add(cross_slot_);
  add(hot_);
  add(live_);
  for (const auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_, &scratch_double_,
                        &reduce_partial_, &label_partial_})
    add(*v);
  for (int k = 0; k < 2; ++k) {
    for (const auto* v : {&nl_count_[k], &nl_index_[k], &nl_pid_[k]}) add(*v);
    for (const auto* v : {&nl_xi_x_[k], &nl_xi_y_[k], &nl_xi_z_[k]}) add(*v);
  }
  return b;
}

// ---- batching ----------------------------------------------------------------------------------
std::unique_ptr<System> System::batch(const std::vector<System*>& solos) {
  if (solos.empty()) throw InputError("run.batch = 0: a batch needs at least one pile");
  const System& s0 = *solos[0];
  int labels = 0;  // a fresh pour has none yet; the others agree
  for (const System* s : solos) labels = std::max(labels, s->n_labels_);
  for (std::size_t q = 0; q < solos.size(); ++q) {
    const System& s = *solos[q];
    if (s.piles_ != 1 || s.n_ != s0.n_ || s.dt_ != s0.dt_ || (s.n_labels_ != 0 && s.n_labels_ != labels) ||
        s.feat_.tangential != s0.feat_.tangential || s.feat_.polydisperse != s0.feat_.polydisperse ||
        s.feat_.tally != s0.feat_.tally || s.feat_.moving_walls != s0.feat_.moving_walls)
      throw InputError("batch: pile " + std::to_string(q) +
                       " differs from pile 0 (grains, time step, labels or kernel features): a batch holds "
                       "realizations of one scene");
  }
  std::vector<GrainSet> sets;
  for (System* s : solos) {
    s->sync_to_host();
    GrainSet g;
    auto put = [&](std::vector<double>& d, const std::vector<real>& v) { d.assign(v.begin(), v.end()); };
    g.x = s->exact_position(0); g.y = s->exact_position(1); g.z = s->exact_position(2); put(g.radius, s->radius_);
    put(g.vx, s->vx_); put(g.vy, s->vy_); put(g.vz, s->vz_);
    put(g.wx, s->wx_); put(g.wy, s->wy_); put(g.wz, s->wz_);
    g.id.assign(s->id_.begin(), s->id_.end());
    sets.push_back(std::move(g));
  }
  EngineConfig cfg = s0.cfg_;
  cfg.dt = 0;  // the step is taken over below (a tap step may exceed the construction-time rule)
  auto b = std::make_unique<System>(cfg, sets);
  b->cfg_ = s0.cfg_;
  b->sync_to_host();
  b->ts_ = s0.ts_;
  b->step_in_epoch_ = 0;
  b->dt_ = s0.dt_;
  b->fprm_.dt = static_cast<real>(b->dt_);
  b->iprm_.dt = static_cast<real>(b->dt_);
  b->t0_ = s0.time();
  b->pile_t0_.clear();
  for (const System* s : solos) b->pile_t0_.push_back(s->time());
  b->n_labels_ = labels;
  b->label_partial_.assign(
      static_cast<std::size_t>(reduce_partials(b->n_, b->piles_)) * b->n_labels_ * kNumEnergyFields, 0);
  if (b->mapped_) dev_enter(b->label_partial_);
  const index_t per = s0.n_;
  for (index_t i = 0; i < b->n_; ++i) {
    const index_t q = b->pile_[i];
    b->copy_grain_state(i, *solos[static_cast<std::size_t>(q)], -q * per);
  }
  b->refresh_side_near();
  for (std::size_t q = 0; q < solos.size(); ++q) b->motions_[q] = solos[q]->motions_[0];
  b->push_to_device();
  b->update_container();
  return b;
}

std::unique_ptr<System> System::extract(int pile) {
  if (pile < 0 || pile >= piles_)
    throw InputError("pile = " + std::to_string(pile) + ": must be in [0, " + std::to_string(piles_) + ")");
  sync_to_host();
  const index_t per = n_ / piles_, first = pile * per;
  GrainSet g;
  auto take = [&](std::vector<double>& d, const auto& v) {
    d.resize(static_cast<std::size_t>(per));
    for (index_t k = 0; k < per; ++k) d[k] = v[order_[first + k]];
  };
  take(g.x, exact_position(0)); take(g.y, exact_position(1)); take(g.z, exact_position(2)); take(g.radius, radius_);
  take(g.vx, vx_); take(g.vy, vy_); take(g.vz, vz_);
  take(g.wx, wx_); take(g.wy, wy_); take(g.wz, wz_);
  EngineConfig cfg = cfg_;
  cfg.dt = 0;
  auto s = std::make_unique<System>(cfg, g);
  s->cfg_ = cfg_;
  s->sync_to_host();
  s->ts_ = ts_;
  s->t0_ = time(pile);
  s->step_in_epoch_ = 0;
  s->dt_ = dt_;
  s->fprm_.dt = static_cast<real>(dt_);
  s->iprm_.dt = static_cast<real>(dt_);
  s->n_labels_ = n_labels_;
  if (s->mapped_) dev_exit(s->label_partial_);
  s->label_partial_.assign(
      static_cast<std::size_t>(reduce_partials(s->n_, 1)) * s->n_labels_ * kNumEnergyFields, 0);
  if (s->mapped_) dev_enter(s->label_partial_);
  for (index_t i = 0; i < s->n_; ++i) s->copy_grain_state(i, *this, first);
  s->refresh_side_near();
  s->motions_[0] = motions_[static_cast<std::size_t>(pile)];
  s->push_to_device();
  s->update_container();
  return s;
}

void System::derive_masses() {
  // From the radius as stored, so that a pour, a restore and a batch of the same grains get the
  // same masses: from the double radius a float build's masses came out a rounding apart, and
  // batched piles left their solo paths at the first step. One material for all grains.
  for (index_t i = 0; i < n_; ++i) {
    const double r = radius_[i], m = sphere_mass(r, cfg_.grain.density);
    inv_mass_[i] = static_cast<real>(1.0 / m);
    inv_inertia_[i] = static_cast<real>(1.0 / (0.4 * m * r * r));
  }
}

void System::copy_grain_state(index_t i, const System& src, index_t delta) {
  // Everything the next step reads that construction recomputed: forces and torques of the
  // current state (computing them advanced the springs), spring histories, ledgers, labels.
  const index_t j = src.order_[id_[i] + delta];
  for (auto [dst, from] : {std::pair{&fx_, &src.fx_}, {&fy_, &src.fy_}, {&fz_, &src.fz_},
                           {&tx_, &src.tx_}, {&ty_, &src.ty_}, {&tz_, &src.tz_}, {&fwall_z_, &src.fwall_z_}})
    (*dst)[i] = (*from)[j];
  label_[i] = src.label_[j];
  for (auto [dst, from] : {std::pair{&work_contact_, &src.work_contact_}, {&work_wall_, &src.work_wall_},
                           {&power_contact_, &src.power_contact_}, {&power_wall_, &src.power_wall_}})
    if (!from->empty()) (*dst)[i] = (*from)[j];
  if (!src.wall_xi_x_.empty())
    for (int w = 0; w < kNumWalls; ++w) {
      wall_xi_x_[w * n_ + i] = src.wall_xi_x_[w * src.n_ + j];
      wall_xi_y_[w * n_ + i] = src.wall_xi_y_[w * src.n_ + j];
      wall_xi_z_[w * n_ + i] = src.wall_xi_z_[w * src.n_ + j];
    }
  if (nl_xi_x_[cur_].empty()) return;
  // Spring histories by partner id: both rows are sorted by partner id.
  const index_t bs = stride_[cur_], ss = src.stride_[src.cur_], on = src.nl_count_[src.cur_][j];
  const index_t* opid = src.nl_pid_[src.cur_].data() + j * ss;
  index_t o = 0;
  for (index_t k = 0; k < nl_count_[cur_][i]; ++k) {
    const std::size_t slot = static_cast<std::size_t>(i * bs + k);
    const index_t want = nl_pid_[cur_][slot] + delta;
    while (o < on && opid[o] < want) ++o;
    const bool found = o < on && opid[o] == want;
    const std::size_t from = static_cast<std::size_t>(j * ss + o);
    nl_xi_x_[cur_][slot] = found ? src.nl_xi_x_[src.cur_][from] : real(0);
    nl_xi_y_[cur_][slot] = found ? src.nl_xi_y_[src.cur_][from] : real(0);
    nl_xi_z_[cur_][slot] = found ? src.nl_xi_z_[src.cur_][from] : real(0);
  }
}

// ---- views -------------------------------------------------------------------------------------
ParticleView System::pview() {
  ParticleView p;
  p.n = n_;
  p.x = x_.data(); p.y = y_.data(); p.z = z_.data();
  p.vx = vx_.data(); p.vy = vy_.data(); p.vz = vz_.data();
  p.wx = wx_.data(); p.wy = wy_.data(); p.wz = wz_.data();
  p.fx = fx_.data(); p.fy = fy_.data(); p.fz = fz_.data();
  p.tx = tx_.data(); p.ty = ty_.data(); p.tz = tz_.data();
  p.radius = radius_.data(); p.inv_mass = inv_mass_.data(); p.inv_inertia = inv_inertia_.data();
  p.id = id_.data();
  p.pile = pile_.data();
  p.x0 = x0_.data(); p.y0 = y0_.data(); p.z0 = z0_.data();
  if constexpr (kKeepRemainders) {
    p.xr = xr_.data(); p.yr = yr_.data(); p.zr = zr_.data();
  }
  return p;
}

NeighborView System::nview(int b) {
  NeighborView v;
  v.n = n_;
  v.stride = stride_[b];
  v.count = nl_count_[b].data();
  v.index = nl_index_[b].data();
  v.partner_id = nl_pid_[b].data();
  v.xi_x = nl_xi_x_[b].empty() ? nullptr : nl_xi_x_[b].data();
  v.xi_y = nl_xi_y_[b].empty() ? nullptr : nl_xi_y_[b].data();
  v.xi_z = nl_xi_z_[b].empty() ? nullptr : nl_xi_z_[b].data();
  return v;
}

PairView System::pairview() {
  PairView v;
  v.stride = stride_[cur_];
  v.npairs = npairs_;
  v.capacity = static_cast<index_t>(pair_first_.size());
  v.lower = pair_lower_.data();
  v.offset = pair_offset_.data();
  v.pair = pair_index_.data();
  v.first = pair_first_.data();
  v.second = pair_second_.data();
  v.slot = pair_slot_.data();
  v.scan = scan_partial_.data();
  // On the host the rows start on a cache line, so none straddles two (offload maps the buffer
  // as it is).
  v.res = TAPDEM_OFFLOAD ? pair_res_.data() : pack_aligned(pair_res_.data());
  v.xi_x = pair_xi_x_.empty() ? nullptr : pair_xi_x_.data();
  v.xi_y = pair_xi_y_.empty() ? nullptr : pair_xi_y_.data();
  v.xi_z = pair_xi_z_.empty() ? nullptr : pair_xi_z_.data();
  if (!pack_.empty()) {
    v.pack = pack_aligned(pack_.data());
    v.pack_rows = pack_rows_;
    v.pack_reach = pack_reach_;
  }
#if !TAPDEM_OFFLOAD
  // Zeroed per call: a small system runs on one thread and leaves the other entries alone.
  contacts_.assign(static_cast<std::size_t>(std::max(1, omp_get_max_threads())), 0);
  v.contacts = contacts_.data();
#endif
  return v;
}

std::int64_t System::contact_count() const {
  if (TAPDEM_OFFLOAD || contacts_.empty()) return -1;
  std::int64_t sum = 0;
  for (const index_t c : contacts_) sum += c;
  return sum;
}

// Sizes the pair scratch for the current list's stride and numbers its pairs. A symmetric list
// of `slots` slots holds at most slots / 2 pairs, so the compact buffers need only that many.
void System::link_pair_scratch() {
  const std::size_t slots = static_cast<std::size_t>(n_) * static_cast<std::size_t>(stride_[cur_]);
  const std::size_t pairs = slots / 2 + 1;
  const bool torque = feat_.tangential != TangentialMode::none;
  if (pair_index_.size() != slots || pair_lower_.size() != static_cast<std::size_t>(n_)) {
    if (mapped_) {
      for (auto* v : {&pair_lower_, &pair_offset_, &pair_index_, &pair_first_, &pair_second_, &pair_slot_})
        dev_exit(*v);
      dev_exit(pair_res_);
      for (auto* v : {&pair_xi_x_, &pair_xi_y_, &pair_xi_z_}) dev_exit(*v);
    }
    pair_lower_.assign(static_cast<std::size_t>(n_), 0);
    pair_offset_.assign(static_cast<std::size_t>(n_) + 1, 0);
    pair_index_.assign(slots, 0);
    for (auto* v : {&pair_first_, &pair_second_, &pair_slot_}) v->assign(pairs, 0);
    pair_res_.assign(pairs * static_cast<std::size_t>(pair_res_width(torque)) + 64 / sizeof(real), 0);
    for (auto* v : {&pair_xi_x_, &pair_xi_y_, &pair_xi_z_}) v->assign(torque ? pairs : 0, 0);
    // Only the vector instances read the pack; offload builds have none.
    const bool pack = !TAPDEM_OFFLOAD && (force_isa_available(ForceIsa::avx512) ||
                                          force_isa_available(ForceIsa::avx2));
    // A ring per thread, 192 KiB each in double whatever the pile.
    const int threads = std::max(1, omp_get_max_threads());
    pack_rows_ = pack ? kPackRowsPerThread * threads : 0;
    pack_.assign(pack ? pack_reals(threads) : 0, 0);
    hot_.assign(pack ? static_cast<std::size_t>(n_) : 0, 0);
    live_.assign(pack ? pairs : 0, 0);
    if (mapped_) {
      for (auto* v : {&pair_lower_, &pair_offset_, &pair_index_, &pair_first_, &pair_second_, &pair_slot_})
        dev_enter(*v);
      dev_enter(pair_res_);
      for (auto* v : {&pair_xi_x_, &pair_xi_y_, &pair_xi_z_}) dev_enter(*v);
    }
  }
  npairs_ = 0;
  index_t np = 0;
  const index_t bad = link_pairs(pview(), nview(cur_), pairview(), &np, on_device_);
  if (bad > 0 || static_cast<std::size_t>(np) >= pairs)
    throw RuntimeFailure("neighbor list is not symmetric (" + std::to_string(bad) +
                         " unmatched slots of one grain, " + std::to_string(np) + " pairs in " +
                         std::to_string(slots) + " slots): internal error, please report");
  npairs_ = np;
  live_known_ = false;  // new pair numbers
  ncross_ = 0;          // link_pairs pointed every slot at its pair again
  cross_split_.clear();
  if (torque) pair_history_from_slots(nview(cur_), pairview(), on_device_);
  if (!pack_.empty()) {
    // How far apart in memory a pair's grains lie, so the force kernel tests its rows' reach
    // once per block of pairs instead of pair by pair.
    index_t reach = 0;
    for (index_t k = 0; k < npairs_; ++k)
      reach = std::max(reach, static_cast<index_t>(std::abs(pair_first_[k] - pair_second_[k])));
    pack_reach_ = reach;
  }
}

WallHistoryView System::wview() {
  WallHistoryView w;
  w.n = n_;
  w.xi_x = wall_xi_x_.empty() ? nullptr : wall_xi_x_.data();
  w.xi_y = wall_xi_y_.empty() ? nullptr : wall_xi_y_.data();
  w.xi_z = wall_xi_z_.empty() ? nullptr : wall_xi_z_.data();
  if (side_near_n_ >= 0) {
    w.side_near = side_near_.data();
    w.side_near_count = side_near_n_;
  }
  return w;
}

void System::refresh_side_near() {
  side_near_n_ = -1;
  // On a device the grains live there, and its force instance tests every grain anyway.
  if (mapped_ || !box_.has_side) return;
  side_near_.resize(static_cast<std::size_t>(n_));
  side_near_n_ = near_side_wall(pview(), wview(), box_.radius, skin_, side_near_.data());
}

TallyView System::tview() {
  TallyView t;
  t.n = n_;
  t.work_contact = work_contact_.data();
  t.work_wall = work_wall_.data();
  t.power_contact = power_contact_.data();
  t.power_wall = power_wall_.data();
  return t;
}

// ---- neighbor list maintenance ----------------------------------------------------------------
void System::rebuild() {
  enter();
  flush_pair_history();  // the reorder and the carry-over read the slots
  ParticleView p = pview();
  real lo[3], hi[3];
  bounding_box(p, lo, hi, on_device_);
  grid_ = make_grid(lo, hi, cutoff_, max_cells_, piles_);
  CellView c{n_,
             max_cells_,
             cell_key_.data(),
             cell_count_.data(),
             cell_start_.data(),
             cell_sorted_.data(),
             scan_partial_.data()};
  bin_particles(p, grid_, c, on_device_);
  if (cfg_.reorder_every > 0 && stats_.rebuilds % cfg_.reorder_every == 0) {
    reorder();
    bin_particles(p, grid_, c, on_device_);
  }
  const bool hist = feat_.tangential != TangentialMode::none;
  const int old = cur_, fresh = 1 - cur_;
  for (;;) {
    const index_t most =
        build_neighbors(p, grid_, c, skin_, nview(old), nview(fresh), hist, on_device_);
    if (most <= stride_[fresh]) break;
    // Overflow: grow only the fresh buffer (the old one still holds the history to carry over).
    ++stats_.overflows;
    const index_t grown = (most + most / 4 + 7) / 8 * 8;
    if (mapped_) {
      for (auto* v : {&nl_index_[fresh], &nl_pid_[fresh]}) dev_exit(*v);
      for (auto* v : {&nl_xi_x_[fresh], &nl_xi_y_[fresh], &nl_xi_z_[fresh], &scratch_real_})
        dev_exit(*v);
      dev_exit(scratch_index_);
    }
    stride_[fresh] = grown;
    const std::size_t slots = static_cast<std::size_t>(n_) * grown;
    nl_index_[fresh].assign(slots, 0);
    nl_pid_[fresh].assign(slots, 0);
    for (auto* v : {&nl_xi_x_[fresh], &nl_xi_y_[fresh], &nl_xi_z_[fresh]})
      v->assign(hist ? slots : 0, 0);
    if (scratch_real_.size() < slots) {
      scratch_real_.assign(slots, 0);
      scratch_index_.assign(slots, 0);
    }
    if (mapped_) {
      for (auto* v : {&nl_index_[fresh], &nl_pid_[fresh]}) dev_enter(*v);
      for (auto* v : {&nl_xi_x_[fresh], &nl_xi_y_[fresh], &nl_xi_z_[fresh], &scratch_real_})
        dev_enter(*v);
      dev_enter(scratch_index_);
    }
  }
  cur_ = fresh;
  link_pair_scratch();
  mark_reference_positions(p, on_device_);
  refresh_side_near();
  ++stats_.rebuilds;
}

void System::reorder() {
  // Every per-grain buffer goes through one scratch and is copied back, so host addresses (and
  // with them the device mappings) never change.
  const index_t* perm = cell_sorted_.data();
  const bool dev = on_device_;
  auto permute_rows = [&](std::vector<real>& v, index_t width, index_t offset) {
    if (v.empty()) return;
    gather_real(v.data() + offset, scratch_real_.data(), perm, n_, width, dev);
    const real* src = scratch_real_.data();
    real* dst = v.data() + offset;
    const index_t m = n_ * width;
    TAPDEM_PARALLEL_FOR(dev)
    for (index_t k = 0; k < m; ++k) dst[k] = src[k];
  };
  auto permute_int = [&](std::vector<index_t>& v, index_t width) {
    if (v.empty()) return;
    gather_index(v.data(), scratch_index_.data(), perm, n_, width, dev);
    const index_t* src = scratch_index_.data();
    index_t* dst = v.data();
    const index_t m = n_ * width;
    TAPDEM_PARALLEL_FOR(dev)
    for (index_t k = 0; k < m; ++k) dst[k] = src[k];
  };
  auto permute_double = [&](std::vector<double>& v) {
    if (v.empty()) return;
    gather_double(v.data(), scratch_double_.data(), perm, n_, dev);
    const double* src = scratch_double_.data();
    double* dst = v.data();
    const index_t n = n_;
    TAPDEM_PARALLEL_FOR(dev)
    for (index_t k = 0; k < n; ++k) dst[k] = src[k];
  };
  for_each_grain_buffer([&](std::vector<real>& v) { permute_rows(v, 1, 0); });
  permute_int(id_, 1);
  permute_int(label_, 1);
  permute_int(pile_, 1);
  permute_int(nl_count_[cur_], 1);
  permute_int(nl_pid_[cur_], stride_[cur_]);
  for (auto* v : {&nl_xi_x_[cur_], &nl_xi_y_[cur_], &nl_xi_z_[cur_]})
    permute_rows(*v, stride_[cur_], 0);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_})
    for (int w = 0; w < kNumWalls; ++w) permute_rows(*v, 1, w * n_);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_}) permute_double(*v);
  refresh_order();
  ++stats_.reorders;
}

void System::refresh_order() { invert_ids(id_.data(), n_, order_.data(), on_device_); }

// ---- stepping ----------------------------------------------------------------------------------
void System::update_container() {
  for (int q = 0; q < piles_; ++q) {
    ContainerMotion& m = motions_[static_cast<std::size_t>(q)];
    const double tau = static_cast<double>(m.steps) * dt_;
    if (m.active && m.finished(tau)) m.active = false;  // the container is back at rest
    box_.z_floor[q] = static_cast<real>(m.z(tau));
    box_.vz[q] = static_cast<real>(m.v(tau));
    box_.z_lid[q] = static_cast<real>(cfg_.lid_height) + box_.z_floor[q];
  }
}

void System::set_time_step(double dt) {
  if (!(std::isfinite(dt) && dt > 0))
    throw InputError("engine.dt = " + format_value(dt) + ": must be > 0 (s)");
  for (std::size_t q = 0; q < pile_t0_.size(); ++q) pile_t0_[q] = time(static_cast<int>(q));
  t0_ = time();
  step_in_epoch_ = 0;
  dt_ = dt;
  fprm_.dt = static_cast<real>(dt);
  iprm_.dt = static_cast<real>(dt);
}

void System::start_tap(double amplitude, double omega) {
  for (int q = 0; q < piles_; ++q) start_tap(q, amplitude, omega);
}

void System::start_tap(int pile, double amplitude, double omega) {
  if (!feat_.moving_walls)
    throw InputError("tap requested but the engine was built without moving walls");
  if (pile < 0 || pile >= piles_)
    throw InputError("pile = " + std::to_string(pile) + ": must be in [0, " + std::to_string(piles_) + ")");
  ContainerMotion& m = motions_[static_cast<std::size_t>(pile)];
  m.amplitude = amplitude;
  m.omega = omega;
  m.t_start = time(pile);
  m.steps = 0;
  m.active = true;
}

bool System::tap_finished() const {
  for (const auto& m : motions_)
    if (m.active) return false;
  return true;
}

bool System::sparse_forces(std::int64_t touching) const {
  return !hot_.empty() && touching >= 0 && touching * 5 < static_cast<std::int64_t>(npairs_);
}

// The pair view of a force call: on a sparse one it lends the kernel the grain marks that let it
// skip the pair sums of idle grains (PairView::hot); the forces are the same to the bit either way.
// `touching`: the last call's contacts (-1: not counted), read before pairview() resets them.
PairView System::force_pairview(std::int64_t touching) {
  const bool sparse = sparse_forces(touching);
  PairView v = pairview();
  if (sparse) v.hot = hot_.data();
  if (!live_.empty()) {
    v.live = live_.data();
    v.live_known = sparse && live_known_;
    // Only a sparse call of a vector instance leaves the entries exact (PairView::live).
    live_known_ = sparse && force_isa_vector(force_isa());
  }
#if !TAPDEM_OFFLOAD
  // The threads' ranges, balanced by their busy times (balance.hpp); a new pile or thread count
  // starts again from the even split.
  const int threads = omp_get_max_threads();
  if (cfg_.balance_threads && threads > 1 && g_host_parallel) {
    const auto len = static_cast<std::size_t>(threads) + 1;
    if (split_.size() != len || split_.back() != n_) {
      split_.resize(len);
      even_split(n_, threads, split_.data());
      snap_split_to_piles(n_, threads, pile_layout(), split_.data());
      busy_.assign(static_cast<std::size_t>(threads), 0.0);
      busy_calls_ = 0;
    }
    v.split = split_.data();
    v.split_threads = threads;
    v.busy = busy_.data();
  }
  if (!mapped_ && threads > 1 && g_host_parallel) {
    if (v.split == nullptr) {
      split_.resize(static_cast<std::size_t>(threads) + 1);
      even_split(n_, threads, split_.data());
    }
    sync_cross(split_.data(), threads);
  } else {
    sync_cross(nullptr, 0);
  }
  if (ncross_ > 0) {
    v.cross = cross_.data();
    v.ncross = ncross_;
  }
#endif
  return v;
}

void System::sync_cross(const index_t* split, int threads) {
  const auto len = static_cast<std::size_t>(threads) + 1;
  if (split != nullptr && !cross_split_.empty() && cross_split_.size() == len &&
      std::equal(cross_split_.begin(), cross_split_.end(), split))
    return;
  const PairView pv = pairview();
  if (ncross_ > 0) unlink_cross_pairs(pv, cross_.data(), cross_slot_.data(), ncross_);
  ncross_ = 0;
  cross_split_.clear();
  if (split == nullptr || npairs_ == 0) return;
  cross_split_.assign(split, split + len);
  bool linked = false;
  const auto room = static_cast<index_t>(cross_.size());
  const index_t need = link_cross_pairs(pv, n_, split, threads, pack_reach_, cross_.data(),
                                        cross_slot_.data(), room, &linked);
  if (!linked && need > room && npairs_ + need <= pv.capacity) {
    cross_.resize(static_cast<std::size_t>(need + need / 4 + 64));
    cross_slot_.resize(cross_.size());
    link_cross_pairs(pv, n_, split, threads, pack_reach_, cross_.data(), cross_slot_.data(),
                     static_cast<index_t>(cross_.size()), &linked);
  }
  ncross_ = linked ? need : 0;
}

// Enough calls that a thread's busy time is not one preemption, few enough to follow a tap's
// phases (a few dozen milliseconds of a 10,000-grain pile).
constexpr int kBalanceCalls = 64;

void System::balance_threads() {
  if (busy_.empty() || ++busy_calls_ < kBalanceCalls) return;
  balance_split(n_, static_cast<int>(busy_.size()), busy_.data(), split_.data(), pile_layout());
  std::fill(busy_.begin(), busy_.end(), 0.0);
  busy_calls_ = 0;
}

void System::compute_forces() {
  enter();
  contact_forces(feat_, pview(), nview(cur_), force_pairview(contact_count()), wview(), box_, fprm_,
                 fwall_z_.data(), nullptr, on_device_);
  balance_threads();
}

void System::forces_and_kick(const IntegrateParams& prm) { forces_and_kick(prm, contact_count(), nullptr); }

void System::forces_and_kick(const IntegrateParams& prm, std::int64_t touching, FirstHalf* first,
                             FirstHalf* next) {
  enter();
  SecondHalf kick{prm, feat_.tally ? tview() : TallyView{}, first, next};
  contact_forces(feat_, pview(), nview(cur_), force_pairview(touching), wview(), box_, fprm_,
                 fwall_z_.data(), &kick, on_device_);
  balance_threads();
}

void System::advance(bool ahead) {
  enter();
  ++step_in_epoch_;
  ++stats_.steps;
  for (auto& m : motions_) ++m.steps;
  update_container();  // the walls' state for this step's forces; the first half does not read it
  const real half = skin_ * real(0.5), rebuild_d2 = half * half;
  // The guard reads this step's own state, so its steps do not run ahead.
  const bool guard = cfg_.guard_every > 0 && stats_.steps % cfg_.guard_every == 0;
  FirstHalf next{iprm_, rebuild_d2};
  FirstHalf* const then = ahead && !guard ? &next : nullptr;
  // The force kernel takes the first half too, so that a step on host threads is one parallel
  // region (FirstHalf), unless the last step took it (ahead_). When the skin no longer holds, it
  // returns before the forces: the list is rebuilt and the forces computed by a second call.
  // The sparse test of both calls uses the last step's count: a call that returns early counts none.
  const std::int64_t touching = contact_count();
  if (ahead_) {
    ahead_ = false;
    if (ahead_moved2_ > rebuild_d2) rebuild();
    forces_and_kick(iprm_, touching, nullptr, then);
  } else {
    FirstHalf first{iprm_, rebuild_d2};
    forces_and_kick(iprm_, touching, &first, then);
    if (first.moved2 > rebuild_d2) {
      rebuild();
      forces_and_kick(iprm_, touching, nullptr, then);
    }
  }
  if (then != nullptr) {
    ahead_ = true;
    ahead_moved2_ = next.moved2;
  }
  if (guard) check_now();
}

void System::check_now() {
  enter();
  ParticleView p = pview();
  const Health h = check_health(p, on_device_);
  auto where = [&](index_t i, const std::string& what, double value, const std::string& limit) {
#if TAPDEM_OFFLOAD
    if (mapped_ && i >= 0) {
      // GCC 12 counts no use of ids in the target update clause and warned it was unused.
      [[maybe_unused]] std::int32_t* ids = id_.data();
#pragma omp target update from(ids[i:1])
    }
#endif
    std::ostringstream s;
    s << "step " << stats_.steps << " (t = " << format_value(time()) << " s): grain id "
      << (i >= 0 ? id_[i] : -1) << ": " << what << " = " << format_value(value) << " (limit "
      << limit << ")";
    return s.str();
  };
  if (!h.finite) throw RuntimeFailure(where(h.worst, "position/velocity", NAN, "finite"));
  const double vlim = cfg_.guard_speed_factor * cfg_.v_max;
  if (h.max_speed2 > vlim * vlim)
    throw RuntimeFailure(where(h.worst, "speed (m/s)", std::sqrt(double(h.max_speed2)),
                               format_value(vlim) + " = " + format_value(cfg_.guard_speed_factor) +
                                   " x v_max: unphysical energy growth"));
  index_t worst = -1;
  const real ov = max_overlap_ratio(p, nview(cur_), box_, worst, on_device_);
  if (ov > cfg_.guard_max_overlap)
    throw RuntimeFailure(where(worst, "overlap / radius", ov,
                               format_value(cfg_.guard_max_overlap) +
                                   "; the time step is too large or the material too soft"));
}

// ---- reductions and queries -------------------------------------------------------------------
void System::kinetic_energy(int pile, double& trans, double& rot) {
  enter();
  const int lo = pile >= 0 ? pile : 0, hi = pile >= 0 ? pile + 1 : piles_;
  std::vector<double> t(static_cast<std::size_t>(hi - lo)), r(t.size());
  tapdem::kinetic_energy(pview(), order_.data(), piles_, lo, hi, reduce_partial_.data(), t.data(),
                         r.data(), on_device_);
  if (pile >= 0) {
    trans = t[0];
    rot = r[0];
    return;
  }
  trans = rot = 0;
  for (int q = 0; q < piles_; ++q) {
    trans += t[static_cast<std::size_t>(q)];
    rot += r[static_cast<std::size_t>(q)];
  }
}

void System::kinetic_energy(double& trans, double& rot) { kinetic_energy(-1, trans, rot); }

void System::set_labels(int pile, const std::vector<std::int32_t>& label_by_id, int n_labels) {
  sync_to_host();
  const index_t per = n_ / piles_;
  for (index_t i = 0; i < n_; ++i) {
    if (pile >= 0 && pile_[i] != pile) continue;
    const std::size_t k = static_cast<std::size_t>(pile >= 0 ? id_[i] - pile * per : id_[i]);
    label_[i] = k < label_by_id.size() ? label_by_id[k] : -1;
  }
  if (n_labels != n_labels_) {
    if (mapped_) dev_exit(label_partial_);
    label_partial_.assign(
        static_cast<std::size_t>(reduce_partials(n_, piles_)) * n_labels * kNumEnergyFields, 0);
    if (mapped_) dev_enter(label_partial_);
    n_labels_ = n_labels;
  }
  dev_to_device(label_);
}

void System::set_labels(const std::vector<std::int32_t>& label_by_id, int n_labels) {
  if (piles_ == 1) return set_labels(0, label_by_id, n_labels);
  // Whole-batch ids: each pile gets its slice, labels counted per pile.
  const std::size_t per = static_cast<std::size_t>(n_ / piles_);
  for (int q = 0; q < piles_; ++q) {
    std::vector<std::int32_t> part(per, -1);
    for (std::size_t k = 0; k < per && q * per + k < label_by_id.size(); ++k) part[k] = label_by_id[q * per + k];
    set_labels(q, part, n_labels);
  }
}

std::vector<double> System::label_energies(int pile, double z_ref) {
  enter();
  const int lo = pile >= 0 ? pile : 0, hi = pile >= 0 ? pile + 1 : piles_;
  std::vector<double> out(static_cast<std::size_t>(hi - lo) * n_labels_ * kNumEnergyFields, 0.0);
  if (n_labels_ == 0) return out;
  tapdem::label_energies(pview(), order_.data(), piles_, lo, hi, label_.data(), n_labels_,
                         static_cast<real>(cfg_.gravity), static_cast<real>(z_ref),
                         label_partial_.data(), out.data(), on_device_);
  return out;
}

std::vector<double> System::label_energies(double z_ref) { return label_energies(piles_ == 1 ? 0 : -1, z_ref); }

std::int64_t System::count_contacts() {
  sync_to_host();
  std::int64_t c = 0;
  const index_t s = stride_[cur_];
  for (index_t i = 0; i < n_; ++i)
    for (index_t k = 0; k < nl_count_[cur_][i]; ++k) {
      const index_t j = nl_index_[cur_][i * s + k];
      if (j <= i) continue;
      const double dx = x_[i] - x_[j], dy = y_[i] - y_[j], dz = z_[i] - z_[j];
      const double rs = radius_[i] + radius_[j];
      if (dx * dx + dy * dy + dz * dz < rs * rs) ++c;
    }
  return c;
}

std::vector<std::int32_t> System::neighbor_ids(index_t i) {
  sync_to_host();
  const index_t s = stride_[cur_];
  return std::vector<std::int32_t>(nl_pid_[cur_].begin() + i * s,
                                   nl_pid_[cur_].begin() + i * s + nl_count_[cur_][i]);
}

// ---- checkpoints -------------------------------------------------------------------------------
template <class F>
void System::for_each_named_real(F&& f) {
  f("x", x_); f("y", y_); f("z", z_);
  f("vx", vx_); f("vy", vy_); f("vz", vz_);
  f("wx", wx_); f("wy", wy_); f("wz", wz_);
  f("fx", fx_); f("fy", fy_); f("fz", fz_);
  f("tx", tx_); f("ty", ty_); f("tz", tz_);
  f("x0", x0_); f("y0", y0_); f("z0", z0_);
  f("radius", radius_); f("fwall_z", fwall_z_);
  f("wall_xi_x", wall_xi_x_); f("wall_xi_y", wall_xi_y_); f("wall_xi_z", wall_xi_z_);
  f("nl_xi_x", nl_xi_x_[cur_]); f("nl_xi_y", nl_xi_y_[cur_]); f("nl_xi_z", nl_xi_z_[cur_]);
}

template <class F>
void System::for_each_named_index(F&& f) {
  f("id", id_); f("label", label_); f("pile", pile_);
  f("nl_count", nl_count_[cur_]); f("nl_index", nl_index_[cur_]); f("nl_pid", nl_pid_[cur_]);
}

System::Snapshot System::snapshot() {
  sync_to_host();
  Snapshot s;
  auto put = [&](const char* name, std::vector<real>& v) {
    s.reals[name] = std::vector<double>(v.begin(), v.end());
  };
  for_each_named_real(put);
  // Float builds: a position with its remainder, which a double holds exactly and restore splits
  // back into the same two floats.
  if constexpr (kKeepRemainders) {
    s.reals["x"] = exact_position(0);
    s.reals["y"] = exact_position(1);
    s.reals["z"] = exact_position(2);
  }
  s.reals["work_contact"] = work_contact_;
  s.reals["work_wall"] = work_wall_;
  s.reals["power_contact"] = power_contact_;
  s.reals["power_wall"] = power_wall_;
  s.reals["clock"] = {t0_, dt_};
  if (!pile_t0_.empty()) s.reals["pile_clock"] = pile_t0_;  // a batch's piles keep their own clocks
  std::vector<double> mot;
  std::vector<std::int64_t> msteps;
  for (const auto& m : motions_) {
    mot.insert(mot.end(), {m.amplitude, m.omega, m.t_start, m.active ? 1.0 : 0.0});
    msteps.push_back(m.steps);
  }
  s.reals["motion"] = mot;
  s.ints["motion_steps"] = msteps;
  auto puti = [&](const char* name, std::vector<index_t>& v) {
    s.ints[name] = std::vector<std::int64_t>(v.begin(), v.end());
  };
  for_each_named_index(puti);
  s.ints["counters"] = {step_in_epoch_, stats_.steps, stats_.rebuilds, stats_.reorders,
                        stats_.overflows, stride_[cur_], n_labels_, n_, piles_};
  return s;
}

void System::restore(const Snapshot& s) {
  auto needi = [&](const std::string& name, std::size_t size) -> const std::vector<std::int64_t>& {
    auto it = s.ints.find(name);
    if (it == s.ints.end() || it->second.size() != size)
      throw IoError("checkpoint: dataset '" + name + "' is missing or has the wrong size");
    return it->second;
  };
  auto need = [&](const std::string& name, std::size_t size) -> const std::vector<double>& {
    auto it = s.reals.find(name);
    if (it == s.reals.end() || it->second.size() != size)
      throw IoError("checkpoint: dataset '" + name + "' is missing or has the wrong size");
    return it->second;
  };
  const auto& ctr = needi("counters", 9);
  if (ctr[7] != n_ || ctr[8] != piles_)
    throw IoError("checkpoint: it holds " + std::to_string(ctr[8]) + " piles of " +
                  std::to_string(ctr[7] / std::max<std::int64_t>(1, ctr[8])) + " grains, the scene " +
                  std::to_string(piles_) + " of " + std::to_string(n_ / piles_));
  const auto& clock = need("clock", 2);
  const auto& mot = need("motion", 4 * static_cast<std::size_t>(piles_));
  const auto& msteps = needi("motion_steps", static_cast<std::size_t>(piles_));
  if (!(std::isfinite(clock[1]) && clock[1] > 0))
    throw IoError("checkpoint: time step " + format_value(clock[1]) + " is not a positive number");
  if (mapped_) unmap_from_device();
  stride_[0] = stride_[1] = static_cast<index_t>(ctr[5]);
  allocate();
  cur_ = 0;
  for_each_named_real([&](const char* name, std::vector<real>& v) {
    const auto& src = need(name, v.size());
    for (std::size_t k = 0; k < v.size(); ++k) v[k] = static_cast<real>(src[k]);
  });
  if constexpr (kKeepRemainders) {
    const char* names[3] = {"x", "y", "z"};
    std::vector<real>* pos[3] = {&x_, &y_, &z_};
    std::vector<real>* rem[3] = {&xr_, &yr_, &zr_};
    for (int a = 0; a < 3; ++a) {
      const auto& src = need(names[a], pos[a]->size());
      for (std::size_t k = 0; k < pos[a]->size(); ++k)
        (*rem[a])[k] = remainder_of(src[k], (*pos[a])[k]);
    }
  }
  // A ledger the engine does not keep is ignored: runs written while scenes with traces still kept
  // one resume without it.
  if (feat_.tally) {
    work_contact_ = need("work_contact", work_contact_.size());
    work_wall_ = need("work_wall", work_wall_.size());
    power_contact_ = need("power_contact", power_contact_.size());
    power_wall_ = need("power_wall", power_wall_.size());
  }
  t0_ = clock[0];
  // A batch's snapshot holds each pile's clock; one written before 2026-12-24, or of one pile, only t0_.
  pile_t0_.clear();
  if (const auto it = s.reals.find("pile_clock");
      piles_ > 1 && it != s.reals.end() && it->second.size() == static_cast<std::size_t>(piles_))
    pile_t0_ = it->second;
  dt_ = clock[1];  // the run may have switched steps after its pour
  fprm_.dt = static_cast<real>(dt_);
  iprm_.dt = static_cast<real>(dt_);
  for (int q = 0; q < piles_; ++q) {
    ContainerMotion& m = motions_[static_cast<std::size_t>(q)];
    m.amplitude = mot[4 * q];
    m.omega = mot[4 * q + 1];
    m.t_start = mot[4 * q + 2];
    m.active = mot[4 * q + 3] != 0;
    m.steps = msteps[static_cast<std::size_t>(q)];
  }
  for_each_named_index([&](const char* name, std::vector<index_t>& v) {
    const auto& src = needi(name, v.size());
    for (std::size_t k = 0; k < v.size(); ++k) v[k] = static_cast<index_t>(src[k]);
  });
  step_in_epoch_ = ctr[0];
  stats_.steps = ctr[1];
  stats_.rebuilds = ctr[2];
  stats_.reorders = ctr[3];
  stats_.overflows = ctr[4];
  derive_masses();
  n_labels_ = static_cast<int>(ctr[6]);
  label_partial_.assign(
      static_cast<std::size_t>(reduce_partials(n_, piles_)) * n_labels_ * kNumEnergyFields, 0);
  if (on_device_) map_to_device();
  refresh_order();
  link_pair_scratch();
  refresh_side_near();
  update_container();
}

}  // namespace tapdem
