// Engine host side (see system.hpp): buffers, device residency, rebuild/reorder policy, stepping.
#include "system.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <unordered_map>

#include "host/errors.hpp"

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
double ContainerMotion::z(double t) const {
  if (!active) return 0;
  const double s = t - t_start;
  if (s <= 0 || s >= kPi / omega) return 0;
  return amplitude * std::sin(omega * s);
}
double ContainerMotion::v(double t) const {
  if (!active) return 0;
  const double s = t - t_start;
  if (s < 0 || s > kPi / omega) return 0;
  return amplitude * omega * std::cos(omega * s);
}
bool ContainerMotion::finished(double t) const { return t - t_start >= kPi / omega; }

// ---- construction ------------------------------------------------------------------------------
System::System(const EngineConfig& cfg, const GrainSet& g) : cfg_(cfg) {
  validate_material(cfg.grain, "grains.");
  validate_material(cfg.wall, "container.wall.");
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
  skin_ = static_cast<real>(cfg.skin > 0 ? cfg.skin : 0.5 * r_max_);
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
  box_.z_lid = static_cast<real>(cfg.lid_height);

  stride_[0] = stride_[1] = std::max(8, cfg.initial_stride);
  allocate();
  auto opt = [](const std::vector<double>& v, std::size_t i) { return v.empty() ? 0.0 : v[i]; };
  for (index_t i = 0; i < n_; ++i) {
    x_[i] = static_cast<real>(g.x[i]);
    y_[i] = static_cast<real>(g.y[i]);
    z_[i] = static_cast<real>(g.z[i]);
    vx_[i] = static_cast<real>(opt(g.vx, i));
    vy_[i] = static_cast<real>(opt(g.vy, i));
    vz_[i] = static_cast<real>(opt(g.vz, i));
    wx_[i] = static_cast<real>(opt(g.wx, i));
    wy_[i] = static_cast<real>(opt(g.wy, i));
    wz_[i] = static_cast<real>(opt(g.wz, i));
    const double r = g.radius[i], m = sphere_mass(r, cfg.grain.density);
    radius_[i] = static_cast<real>(r);
    inv_mass_[i] = static_cast<real>(1.0 / m);
    inv_inertia_[i] = static_cast<real>(1.0 / (0.4 * m * r * r));
    id_[i] = g.id.empty() ? i : g.id[i];
    label_[i] = -1;
  }
  on_device_ = false;
#if TAPDEM_OFFLOAD
  on_device_ = cfg.use_device && omp_get_num_devices() > 0;
#endif
  if (on_device_) map_to_device();
  enter();
  update_container();
  rebuild();
  compute_forces();
  if (feat_.tally) {
    // Seed the trapezoid rule with the powers at t0 (a zero-length second half step).
    IntegrateParams zero = iprm_;
    zero.dt = 0;
    TallyView tv = tview();
    integrate_second_half(pview(), zero, &tv, fwall_z_.data(), box_.vz, on_device_);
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
}

void System::allocate() {
  const std::size_t n = static_cast<std::size_t>(n_);
  for_each_grain_buffer([n](std::vector<real>& v) { v.assign(n, real(0)); });
  id_.assign(n, 0);
  label_.assign(n, -1);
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
  cell_sorted_.assign(n, 0);
  scratch_real_.assign(n * static_cast<std::size_t>(std::max(stride_[0], stride_[1])), 0);
  scratch_index_.assign(scratch_real_.size(), 0);
  scratch_double_.assign(n, 0);
  reduce_partial_.assign(2 * reduce_chunks(n_), 0);
}

void System::map_to_device() {
  for_each_grain_buffer([](std::vector<real>& v) { dev_enter(v); });
  for (auto* v : {&id_, &label_}) dev_enter(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_, &scratch_real_}) dev_enter(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_, &scratch_double_,
                  &reduce_partial_, &label_partial_})
    dev_enter(*v);
  for (auto* v : {&cell_key_, &cell_count_, &cell_start_, &cell_sorted_, &scratch_index_})
    dev_enter(*v);
  for (int b = 0; b < 2; ++b) {
    for (auto* v : {&nl_count_[b], &nl_index_[b], &nl_pid_[b]}) dev_enter(*v);
    for (auto* v : {&nl_xi_x_[b], &nl_xi_y_[b], &nl_xi_z_[b]}) dev_enter(*v);
  }
  mapped_ = true;
}

void System::unmap_from_device() {
  for_each_grain_buffer([](std::vector<real>& v) { dev_exit(v); });
  for (auto* v : {&id_, &label_}) dev_exit(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_, &scratch_real_}) dev_exit(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_, &scratch_double_,
                  &reduce_partial_, &label_partial_})
    dev_exit(*v);
  for (auto* v : {&cell_key_, &cell_count_, &cell_start_, &cell_sorted_, &scratch_index_})
    dev_exit(*v);
  for (int b = 0; b < 2; ++b) {
    for (auto* v : {&nl_count_[b], &nl_index_[b], &nl_pid_[b]}) dev_exit(*v);
    for (auto* v : {&nl_xi_x_[b], &nl_xi_y_[b], &nl_xi_z_[b]}) dev_exit(*v);
  }
  mapped_ = false;
}

void System::sync_to_host() {
  if (!mapped_) return;
  for_each_grain_buffer([](std::vector<real>& v) { dev_to_host(v); });
  for (auto* v : {&id_, &label_}) dev_to_host(*v);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_}) dev_to_host(*v);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_}) dev_to_host(*v);
  for (auto* v : {&nl_count_[cur_], &nl_index_[cur_], &nl_pid_[cur_]}) dev_to_host(*v);
  for (auto* v : {&nl_xi_x_[cur_], &nl_xi_y_[cur_], &nl_xi_z_[cur_]}) dev_to_host(*v);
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
  p.x0 = x0_.data(); p.y0 = y0_.data(); p.z0 = z0_.data();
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

WallHistoryView System::wview() {
  WallHistoryView w;
  w.n = n_;
  w.xi_x = wall_xi_x_.empty() ? nullptr : wall_xi_x_.data();
  w.xi_y = wall_xi_y_.empty() ? nullptr : wall_xi_y_.data();
  w.xi_z = wall_xi_z_.empty() ? nullptr : wall_xi_z_.data();
  return w;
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
  ParticleView p = pview();
  real lo[3], hi[3];
  bounding_box(p, lo, hi, on_device_);
  grid_ = make_grid(lo, hi, cutoff_, max_cells_);
  CellView c{n_, max_cells_, cell_key_.data(), cell_count_.data(), cell_start_.data(),
             cell_sorted_.data()};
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
  mark_reference_positions(p, on_device_);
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
  permute_int(nl_count_[cur_], 1);
  permute_int(nl_pid_[cur_], stride_[cur_]);
  for (auto* v : {&nl_xi_x_[cur_], &nl_xi_y_[cur_], &nl_xi_z_[cur_]})
    permute_rows(*v, stride_[cur_], 0);
  for (auto* v : {&wall_xi_x_, &wall_xi_y_, &wall_xi_z_})
    for (int w = 0; w < kNumWalls; ++w) permute_rows(*v, 1, w * n_);
  for (auto* v : {&work_contact_, &work_wall_, &power_contact_, &power_wall_}) permute_double(*v);
  ++stats_.reorders;
}

// ---- stepping ----------------------------------------------------------------------------------
void System::update_container() {
  const double t = time();
  box_.z_floor = static_cast<real>(motion_.z(t));
  box_.vz = static_cast<real>(motion_.v(t));
  if (motion_.active && motion_.finished(t)) {
    motion_.active = false;  // the container is back at rest
    box_.z_floor = 0;
    box_.vz = 0;
  }
}

void System::set_time_step(double dt) {
  if (!(std::isfinite(dt) && dt > 0))
    throw InputError("engine.dt = " + format_value(dt) + ": must be > 0 (s)");
  t0_ = time();
  step_in_epoch_ = 0;
  dt_ = dt;
  fprm_.dt = static_cast<real>(dt);
  iprm_.dt = static_cast<real>(dt);
}

void System::start_tap(double amplitude, double omega) {
  if (!feat_.moving_walls)
    throw InputError("tap requested but the engine was built without moving walls");
  motion_.amplitude = amplitude;
  motion_.omega = omega;
  motion_.t_start = time();
  motion_.active = true;
}

void System::compute_forces() {
  enter();
  contact_forces(feat_, pview(), nview(cur_), wview(), box_, fprm_, fwall_z_.data(), on_device_);
}

void System::step() {
  enter();
  ParticleView p = pview();
  integrate_first_half(p, iprm_, on_device_);
  ++step_in_epoch_;
  ++stats_.steps;
  update_container();
  const real half = skin_ * real(0.5);
  if (max_displacement2(p, on_device_) > half * half) rebuild();
  compute_forces();
  if (feat_.tally) {
    TallyView tv = tview();
    integrate_second_half(p, iprm_, &tv, fwall_z_.data(), box_.vz, on_device_);
  } else {
    integrate_second_half(p, iprm_, nullptr, nullptr, 0, on_device_);
  }
  if (cfg_.guard_every > 0 && stats_.steps % cfg_.guard_every == 0) check_now();
}

void System::check_now() {
  enter();
  ParticleView p = pview();
  const Health h = check_health(p, on_device_);
  auto where = [&](index_t i, const std::string& what, double value, const std::string& limit) {
#if TAPDEM_OFFLOAD
    if (mapped_ && i >= 0) {
      std::int32_t* ids = id_.data();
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
void System::kinetic_energy(double& trans, double& rot) {
  enter();
  tapdem::kinetic_energy(pview(), reduce_partial_.data(), trans, rot, on_device_);
}

void System::set_labels(const std::vector<std::int32_t>& label_by_id, int n_labels) {
  sync_to_host();
  for (index_t i = 0; i < n_; ++i) {
    const std::size_t k = static_cast<std::size_t>(id_[i]);
    label_[i] = k < label_by_id.size() ? label_by_id[k] : -1;
  }
  if (n_labels != n_labels_) {
    if (mapped_) dev_exit(label_partial_);
    label_partial_.assign(
        static_cast<std::size_t>(reduce_chunks(n_)) * n_labels * kNumEnergyFields, 0);
    if (mapped_) dev_enter(label_partial_);
    n_labels_ = n_labels;
  }
  dev_to_device(label_);
}

std::vector<double> System::label_energies(double z_ref) {
  enter();
  std::vector<double> out(static_cast<std::size_t>(n_labels_) * kNumEnergyFields, 0.0);
  if (n_labels_ == 0) return out;
  tapdem::label_energies(pview(), label_.data(), n_labels_, static_cast<real>(cfg_.gravity),
                         static_cast<real>(z_ref), label_partial_.data(), out.data(), on_device_);
  return out;
}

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
  f("id", id_); f("label", label_);
  f("nl_count", nl_count_[cur_]); f("nl_index", nl_index_[cur_]); f("nl_pid", nl_pid_[cur_]);
}

System::Snapshot System::snapshot() {
  sync_to_host();
  Snapshot s;
  auto put = [&](const char* name, std::vector<real>& v) {
    s.reals[name] = std::vector<double>(v.begin(), v.end());
  };
  for_each_named_real(put);
  s.reals["work_contact"] = work_contact_;
  s.reals["work_wall"] = work_wall_;
  s.reals["power_contact"] = power_contact_;
  s.reals["power_wall"] = power_wall_;
  s.reals["clock"] = {t0_, dt_, motion_.amplitude, motion_.omega, motion_.t_start,
                      motion_.active ? 1.0 : 0.0};
  auto puti = [&](const char* name, std::vector<index_t>& v) {
    s.ints[name] = std::vector<std::int64_t>(v.begin(), v.end());
  };
  for_each_named_index(puti);
  s.ints["counters"] = {step_in_epoch_, stats_.steps, stats_.rebuilds, stats_.reorders,
                        stats_.overflows, stride_[cur_], n_labels_, n_};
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
  const auto& ctr = needi("counters", 8);
  if (ctr[7] != n_)
    throw IoError("checkpoint: it holds " + std::to_string(ctr[7]) + " grains, the scene " +
                  std::to_string(n_));
  const auto& clock = need("clock", 6);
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
  work_contact_ = need("work_contact", work_contact_.size());
  work_wall_ = need("work_wall", work_wall_.size());
  power_contact_ = need("power_contact", power_contact_.size());
  power_wall_ = need("power_wall", power_wall_.size());
  t0_ = clock[0];
  dt_ = clock[1];  // the run may have switched steps after its pour
  fprm_.dt = static_cast<real>(dt_);
  iprm_.dt = static_cast<real>(dt_);
  motion_.amplitude = clock[2];
  motion_.omega = clock[3];
  motion_.t_start = clock[4];
  motion_.active = clock[5] != 0;
  for_each_named_index([&](const char* name, std::vector<index_t>& v) {
    const auto& src = needi(name, v.size());
    for (std::size_t k = 0; k < v.size(); ++k) v[k] = static_cast<index_t>(src[k]);
  });
  step_in_epoch_ = ctr[0];
  stats_.steps = ctr[1];
  stats_.rebuilds = ctr[2];
  stats_.reorders = ctr[3];
  stats_.overflows = ctr[4];
  // Masses follow the radii: the grains are of the scene's one material.
  for (index_t i = 0; i < n_; ++i) {
    const double r = radius_[i], m = sphere_mass(r, cfg_.grain.density);
    inv_mass_[i] = static_cast<real>(1.0 / m);
    inv_inertia_[i] = static_cast<real>(1.0 / (0.4 * m * r * r));
  }
  n_labels_ = static_cast<int>(ctr[6]);
  label_partial_.assign(
      static_cast<std::size_t>(reduce_chunks(n_)) * n_labels_ * kNumEnergyFields, 0);
  if (on_device_) map_to_device();
  update_container();
}

}  // namespace tapdem
