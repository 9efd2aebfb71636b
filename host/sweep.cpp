// Parameter sweeps (see sweep.hpp): sweep files expanded into runs, the sweep directory and its
// recorded plan, one run executed under a lock, the aggregate across realizations, cost summaries.
#include "host/sweep.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <sstream>

#include <toml++/toml.h>

#include "host/analyze.hpp"
#include "host/checkpoint.hpp"
#include "host/errors.hpp"
#include "host/h5util.hpp"
#include "host/material.hpp"
#include "host/protocol.hpp"
#include "host/results.hpp"
#include "host/runner.hpp"

namespace tapdem {

namespace fs = std::filesystem;

namespace {

// Salt of the point seeds, so that they never coincide with the runner's (realization, pour) seeds
// derived from the same base.
constexpr std::uint64_t kSweepSeedSalt = 0x5357454550ull;  // "SWEEP"

std::string fnv1a_hex(std::string_view s) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : s) {
    h ^= c;
    h *= 0x100000001b3ull;
  }
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

std::string g(double v, int digits = 4) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.*g", digits, v);
  return buf;
}

std::string padded(int i) {
  char buf[24];
  std::snprintf(buf, sizeof buf, "%04d", i);
  return buf;
}

// Shortest text that reads back to the same double, always recognisable as a TOML float.
std::string exact_double(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  std::string s(buf, r.ptr);
  if (s.find_first_of(".eE") == std::string::npos) s += ".0";
  return s;
}

std::string quote(std::string_view s) {
  std::string o = "\"";
  for (unsigned char c : s) {
    switch (c) {
      case '"': o += "\\\""; break;
      case '\\': o += "\\\\"; break;
      case '\n': o += "\\n"; break;
      case '\t': o += "\\t"; break;
      case '\r': o += "\\r"; break;
      case '\b': o += "\\b"; break;
      case '\f': o += "\\f"; break;
      default:
        if (c < 0x20 || c == 0x7f) {
          char b[8];
          std::snprintf(b, sizeof b, "\\u%04x", c);
          o += b;
        } else {
          o += static_cast<char>(c);
        }
    }
  }
  return o + "\"";
}

bool bare_key(std::string_view k) {
  return !k.empty() && std::all_of(k.begin(), k.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-';
  });
}

std::string render_key(std::string_view k) { return bare_key(k) ? std::string(k) : quote(k); }

std::string join(const std::vector<std::string>& v, const std::string& sep) {
  std::string o;
  for (std::size_t i = 0; i < v.size(); ++i) o += (i ? sep : "") + v[i];
  return o;
}

std::string toml_strings(const std::vector<std::string>& v) {
  std::string o = "[";
  for (std::size_t i = 0; i < v.size(); ++i) o += (i ? ", " : "") + quote(v[i]);
  return o + "]";
}

// A value on one line in TOML syntax, as an override's VALUE (apply_override refuses newlines).
std::string render_value(const toml::node& n, const std::string& where) {
  if (auto s = n.as_string()) return quote(s->get());
  if (auto i = n.as_integer()) return std::to_string(i->get());
  if (auto f = n.as_floating_point()) return exact_double(f->get());
  if (auto b = n.as_boolean()) return b->get() ? "true" : "false";
  if (auto a = n.as_array()) {
    std::string o = "[";
    for (std::size_t i = 0; i < a->size(); ++i) o += (i ? ", " : "") + render_value(*a->get(i), where);
    return o + "]";
  }
  if (auto t = n.as_table()) {
    std::string o = "{";
    bool first = true;
    for (auto&& [k, v] : *t) {
      o += (first ? "" : ", ") + render_key(k.str()) + " = " + render_value(v, where);
      first = false;
    }
    return o + "}";
  }
  throw InputError(where + ": dates and times are not scene values");
}

int line_of(const toml::node& n) { return static_cast<int>(n.source().begin.line); }
std::pair<int, int> pos_of(const toml::node& n) {
  return {static_cast<int>(n.source().begin.line), static_cast<int>(n.source().begin.column)};
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> d(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) d[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t prev = d[0];
    d[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t cur = d[j];
      d[j] = std::min({d[j] + 1, d[j - 1] + 1, prev + (a[i - 1] == b[j - 1] ? 0 : 1)});
      prev = cur;
    }
  }
  return d[b.size()];
}

// A sweep-file value that sets a scene key: KEY=VALUE and where it was written.
struct Setting {
  std::string key, value;  // value in TOML syntax
  int line = 0;
  std::string override_text() const { return key + "=" + value; }
};

// Leaves of a table as dotted keys. Tables written as [a.b] or with dotted keys are descended
// into; inline tables are values, so `container.wall = {friction = 0.2}` replaces the whole table
// exactly as `--set` does.
void flatten(const toml::table& t, const std::string& prefix, std::vector<std::pair<std::string, const toml::node*>>& out) {
  for (auto&& [k, v] : t) {
    const std::string key = prefix.empty() ? std::string(k.str()) : prefix + "." + std::string(k.str());
    if (auto sub = v.as_table(); sub && !sub->is_inline()) flatten(*sub, key, out);
    else out.emplace_back(key, &v);
  }
  std::stable_sort(out.begin(), out.end(), [](const auto& a, const auto& b) { return pos_of(*a.second) < pos_of(*b.second); });
}

class SweepReader {
 public:
  SweepReader(std::string_view text, std::string source, std::string base_dir)
      : text_(text), src_(std::move(source)), base_dir_(std::move(base_dir)) {}

  SweepPlan read() {
    try {
      check_toml_text(text_, src_);
      root_ = toml::parse(text_, std::string_view(src_));
    } catch (const toml::parse_error& e) {
      const auto& b = e.source().begin;
      throw InputError(src_ + ":" + std::to_string(b.line) + ":" + std::to_string(b.column) +
                       ": malformed TOML: " + std::string(e.description()));
    }
    only(root_, "", {"sweep", "fixed", "axes", "variants"});
    read_header();
    read_fixed();
    read_axes();
    expand();
    return std::move(plan_);
  }

 private:
  std::string at(const toml::node& n) const { return src_ + ":" + std::to_string(line_of(n)); }

  [[noreturn]] void fail(const toml::node& n, const std::string& key, const std::string& rule) const {
    std::string shown;
    try {
      shown = render_value(n, at(n));
    } catch (const InputError&) {
      shown = "<date or time>";
    }
    throw InputError(at(n) + ": " + key + " = " + shown + ": " + rule);
  }

  void only(const toml::table& t, const std::string& path, const std::vector<std::string>& allowed) const {
    for (auto&& [k, v] : t) {
      const std::string name(k.str());
      if (std::find(allowed.begin(), allowed.end(), name) != allowed.end()) continue;
      std::string best;
      std::size_t d = std::string::npos;
      for (const auto& a : allowed)
        if (edit_distance(name, a) < d) d = edit_distance(name, a), best = a;
      const std::string full = path.empty() ? name : path + "." + name;
      std::string rule = "unknown key of a sweep file; ";
      if (d <= std::max<std::size_t>(2, name.size() / 3)) rule += "did you mean '" + (path.empty() ? best : path + "." + best) + "'?";
      else rule += "valid keys here: " + join(allowed, ", ");
      if (path.empty() && v.is_table() == false)
        rule += " (scene keys to vary go under [axes], fixed ones under [fixed])";
      throw InputError(src_ + ":" + std::to_string(k.source().begin.line) + ": " + full + " = " +
                       (v.is_table() ? std::string("<table>") : render_value(v, at(v))) + ": " + rule);
    }
  }

  const toml::table* table(const toml::table& parent, const std::string& name) const {
    const toml::node* n = parent.get(name);
    if (!n) return nullptr;
    if (!n->is_table()) fail(*n, name, "must be a table ([" + name + "])");
    return n->as_table();
  }

  void read_header() {
    const toml::table* s = table(root_, "sweep");
    if (!s)
      throw InputError(src_ + ": [sweep]: required; it names the base scene: [sweep] scene = \"FILE.toml\"");
    only(*s, "sweep", {"name", "description", "scene", "realizations", "seed", "seeds"});
    auto str = [&](const char* k) -> std::optional<std::string> {
      const toml::node* n = s->get(k);
      if (!n) return std::nullopt;
      if (!n->is_string()) fail(*n, std::string("sweep.") + k, "must be a string");
      return n->as_string()->get();
    };
    std::string stem = fs::path(src_).stem().string();
    for (char& c : stem)
      if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.')) c = '_';
    plan_.name = str("name").value_or(stem.empty() ? "sweep" : stem.substr(0, 64));
    if (plan_.name.empty() || plan_.name.size() > 64 ||
        !std::all_of(plan_.name.begin(), plan_.name.end(), [](char c) {
          return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.';
        }))
      fail(*s->get("name"), "sweep.name", "must be 1-64 characters of A-Z a-z 0-9 _ . -");
    plan_.description = str("description").value_or("");
    const auto scene = str("scene");
    if (!scene) throw InputError(at(*s) + ": sweep.scene = <missing>: required; the base scene, a path relative to " + src_);
    if (scene->empty()) fail(*s->get("scene"), "sweep.scene", "must name a scene file");
    plan_.base_scene = *scene;
    base_path_ = fs::path(*scene).is_absolute() ? *scene : (fs::path(base_dir_) / *scene).lexically_normal().string();
    std::error_code ec;
    if (!fs::is_regular_file(base_path_, ec))
      fail(*s->get("scene"), "sweep.scene", "no such scene file (" + base_path_ + "; paths are relative to the sweep file)");
    if (const toml::node* n = s->get("realizations")) {
      const auto i = n->as_integer();
      if (!i || i->get() < 1 || i->get() > 1'000'000)
        fail(*n, "sweep.realizations", "must be an integer in [1, 1000000] (runs per point)");
      realizations_ = Setting{"run.realizations", std::to_string(i->get()), line_of(*n)};
    }
    if (const toml::node* n = s->get("seed")) {
      const auto i = n->as_integer();
      if (!i || i->get() < 0) fail(*n, "sweep.seed", "must be an integer >= 0 (the base seed of the point seeds)");
      seed_ = static_cast<std::uint64_t>(i->get());
    }
    if (const toml::node* n = s->get("seeds")) {
      const auto v = n->as_string();
      if (!v || (v->get() != "per_point" && v->get() != "shared"))
        fail(*n, "sweep.seeds", "must be \"per_point\" (each point its own seed) or \"shared\" (every point the base seed)");
      plan_.shared_seeds = v->get() == "shared";
    }
  }

  // Keys a sweep may not set: seeds are derived here, provenance is written by tapdem.
  void check_key(const std::string& key, const toml::node& n, const std::string& shown_key) const {
    if (key == "run.seed" || key.rfind("run.seed.", 0) == 0 || key == "run")
      fail(n, shown_key, "the seeds of the points are derived from [sweep] seed (default: the base scene's "
                         "run.seed) and each point's position; set sweep.seed instead");
    if (key == "provenance" || key.rfind("provenance.", 0) == 0)
      fail(n, shown_key, "provenance is written by tapdem and cannot be set");
    if (realizations_ && (key == "run.realizations"))
      fail(n, shown_key, "also given as sweep.realizations; give it in one place");
    if (set_keys_.count(key)) fail(n, shown_key, "set twice in this sweep file (in [fixed], [axes] or a variant axis)");
  }

  void read_fixed() {
    const toml::table* f = table(root_, "fixed");
    if (!f) return;
    std::vector<std::pair<std::string, const toml::node*>> leaves;
    flatten(*f, "", leaves);
    for (const auto& [key, n] : leaves) {
      check_key(key, *n, "fixed." + key);
      set_keys_.insert(key);
      fixed_.push_back({key, render_value(*n, at(*n)), line_of(*n)});
    }
  }

  void read_axes() {
    struct Pending {
      std::pair<int, int> pos;
      SweepAxis axis;
    };
    std::vector<Pending> all;
    if (const toml::table* a = table(root_, "axes")) {
      std::vector<std::pair<std::string, const toml::node*>> leaves;
      flatten(*a, "", leaves);
      for (const auto& [key, n] : leaves) {
        const std::string shown = "axes." + key;
        const toml::array* arr = n->as_array();
        if (!arr) fail(*n, shown, "must be an array of the values to sweep, e.g. [0.1, 0.3, 0.5]");
        if (arr->empty()) fail(*n, shown, "must have at least one value");
        check_key(key, *n, shown);
        set_keys_.insert(key);
        SweepAxis ax;
        ax.key = key;
        std::set<std::string> seen;
        for (std::size_t i = 0; i < arr->size(); ++i) {
          const toml::node& e = *arr->get(i);
          const std::string v = render_value(e, at(e));
          if (!seen.insert(v).second) fail(e, shown + "." + std::to_string(i), "appears twice in the axis");
          ax.labels.push_back(v);
          ax.overrides.push_back({key + "=" + v});
          ax.lines.push_back(line_of(e) > 0 ? line_of(e) : line_of(*n));
        }
        all.push_back({pos_of(*n), std::move(ax)});
      }
    }
    if (const toml::table* v = table(root_, "variants")) {
      for (auto&& [name, node] : *v) {
        const std::string axis = std::string(name.str());
        const std::string shown = "variants." + axis;
        const toml::table* vt = node.as_table();
        if (!vt) fail(node, shown, "must be a table of named variants: [variants." + axis + "] NAME = { KEY = VALUE, ... }");
        if (vt->empty()) fail(node, shown, "must have at least one variant");
        if (axis_names_.count(axis)) fail(node, shown, "a second axis of this name");
        axis_names_.insert(axis);
        std::vector<std::pair<std::pair<int, int>, std::string>> order;
        for (auto&& [vn, vv] : *vt) order.push_back({pos_of(vv), std::string(vn.str())});
        std::sort(order.begin(), order.end());
        SweepAxis ax;
        ax.key = axis;
        ax.variant = true;
        std::set<std::string> keys_here;
        for (const auto& [pos, vname] : order) {
          const toml::node& vv = *vt->get(vname);
          const std::string vshown = shown + "." + vname;
          if (vname.empty() || vname.size() > 64 || !std::all_of(vname.begin(), vname.end(), [](char c) {
                return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.';
              }))
            fail(vv, vshown, "a variant's name must be 1-64 characters of A-Z a-z 0-9 _ . -");
          const toml::table* sets = vv.as_table();
          if (!sets) fail(vv, vshown, "must be a table of scene keys, e.g. { protocol.leg.0.taps = 10 }");
          std::vector<std::pair<std::string, const toml::node*>> leaves;
          for (auto&& [k, x] : *sets) {
            const std::string key(k.str());
            if (auto sub = x.as_table(); sub && !sub->is_inline()) flatten(*sub, key, leaves);
            else leaves.emplace_back(key, &x);
          }
          std::stable_sort(leaves.begin(), leaves.end(),
                           [](const auto& a, const auto& b) { return pos_of(*a.second) < pos_of(*b.second); });
          std::vector<std::string> ovs;
          for (const auto& [key, n] : leaves) {
            const std::string s = vshown + "." + key;
            if (set_keys_.count(key)) fail(*n, s, "set in [fixed] or [axes] as well; give it in one place");
            check_key(key, *n, s);
            keys_here.insert(key);
            ovs.push_back(key + "=" + render_value(*n, at(*n)));
          }
          ax.labels.push_back(vname);
          ax.overrides.push_back(std::move(ovs));
          ax.lines.push_back(line_of(vv));
        }
        // Variants of one axis may share keys; other axes may not touch them.
        for (const auto& k : keys_here) set_keys_.insert(k);
        all.push_back({pos_of(node), std::move(ax)});
      }
    }
    std::stable_sort(all.begin(), all.end(), [](const Pending& a, const Pending& b) { return a.pos < b.pos; });
    for (auto& p : all) plan_.axes.push_back(std::move(p.axis));
  }

  // Where an override came from, to restate the loader's "--set KEY=VALUE: ..." at its line.
  std::string relocate(const std::string& msg, const std::vector<std::pair<std::string, int>>& origin,
                       const std::string& context) const {
    for (const auto& [ov, line] : origin) {
      const std::string prefix = "--set " + ov + ": ";
      if (msg.rfind(prefix, 0) == 0) {
        std::string rest = msg.substr(prefix.size());
        return src_ + ":" + std::to_string(line) + ": " + rest + context;
      }
    }
    return msg + context;
  }

  Scene load_point(const std::vector<std::pair<std::string, int>>& origin, const std::string& context) const {
    std::vector<std::string> ovs;
    for (const auto& o : origin) ovs.push_back(o.first);
    try {
      Scene s = load_scene(base_path_, ovs);
      // The stored scene must not depend on where the sweep was started from.
      s.source = plan_.base_scene;
      return s;
    } catch (const InputError& e) {
      throw InputError(relocate(e.what(), origin, context));
    }
  }

  void expand() {
    std::vector<std::pair<std::string, int>> common;
    for (const auto& f : fixed_) common.emplace_back(f.override_text(), f.line);
    if (realizations_) common.emplace_back(realizations_->override_text(), realizations_->line);
    // The base seed defaults to the base scene's (with the fixed settings, which are checked here
    // once rather than at every point); with sweep.seed the points alone need to be valid scenes.
    plan_.base_seed = seed_ ? *seed_ : load_point(common, " (in the base scene with the sweep's fixed settings)").seed;
    double points = 1;
    for (const auto& a : plan_.axes) points *= static_cast<double>(a.labels.size());
    if (points > static_cast<double>(kMaxSweepRuns))
      throw InputError(src_ + ": the axes give " + g(points, 12) + " points: must be <= " +
                       std::to_string(kMaxSweepRuns));
    const int P = static_cast<int>(points);
    std::int64_t runs = 0;
    for (int p = 0; p < P; ++p) {
      SweepPoint pt;
      pt.index = p;
      pt.dir = "p" + padded(p);
      std::vector<int> v(plan_.axes.size());
      for (int a = static_cast<int>(plan_.axes.size()) - 1, rest = p; a >= 0; --a) {
        const int n = static_cast<int>(plan_.axes[a].labels.size());
        v[a] = rest % n;
        rest /= n;
      }
      auto origin = common;
      std::vector<std::string> label;
      for (std::size_t a = 0; a < plan_.axes.size(); ++a) {
        const SweepAxis& ax = plan_.axes[a];
        const auto k = static_cast<std::size_t>(v[a]);
        pt.values.push_back(ax.labels[k]);
        label.push_back(ax.key + "=" + ax.labels[k]);
        for (const auto& ov : ax.overrides[k]) origin.emplace_back(ov, ax.lines[k]);
      }
      pt.label = label.empty() ? "base" : join(label, ", ");
      pt.seed = plan_.shared_seeds ? plan_.base_seed
                                   : derive_seed(plan_.base_seed, static_cast<std::uint64_t>(p), kSweepSeedSalt) >> 1;
      origin.emplace_back("run.seed=" + std::to_string(pt.seed), 0);
      const std::string context = " (sweep point " + std::to_string(p) + ": " + pt.label + ")";
      pt.scene = load_point(origin, context);
      for (const auto& o : origin) pt.overrides.push_back(o.first);
      pt.realizations = pt.scene.realizations;
      pt.dt = scene_time_step(pt.scene);
      pt.particle_steps = estimate_cost(pt.scene, pt.dt).particle_steps;
      pt.taps = static_cast<std::int64_t>(total_taps(pt.scene));
      pt.scene_toml = effective_scene_toml(pt.scene);
      pt.scene_digest = fnv1a_hex(pt.scene_toml);
      runs += pt.realizations;
      if (runs > kMaxSweepRuns)
        throw InputError(src_ + ": the sweep expands into more than " + std::to_string(kMaxSweepRuns) + " runs");
      plan_.points.push_back(std::move(pt));
    }
    for (const SweepPoint& pt : plan_.points)
      for (int k = 0; k < pt.realizations; ++k) {
        SweepRun r;
        r.index = static_cast<int>(plan_.runs.size());
        r.point = pt.index;
        r.realization = k;
        r.dir = pt.dir + "/r" + padded(k);
        r.particle_steps = pt.particle_steps / pt.realizations;
        plan_.runs.push_back(r);
        plan_.particle_steps += r.particle_steps;
      }
    plan_.sweep_text = std::string(text_);
    plan_.sweep_digest = fnv1a_hex(text_);
    plan_.plan_toml = plan_toml(plan_);
  }

 public:
  static std::string plan_toml(const SweepPlan& p) {
    std::ostringstream o;
    o << "# tapdem sweep plan (docs/cluster.md). `tapdem sweep run` records it in the sweep directory and\n"
         "# refuses a directory whose plan differs; the same sweep file and base scene give this text exactly.\n";
    o << "format = " << quote(kSweepPlanFormat) << "\n";
    o << "format_version = " << kSweepFormatVersion << "\n";
    o << "name = " << quote(p.name) << "\n";
    o << "description = " << quote(p.description) << "\n";
    o << "base_scene = " << quote(p.base_scene) << "\n";
    o << "sweep_digest = " << quote(p.sweep_digest) << "  # FNV-1a 64 of the sweep file\n";
    o << "seeds = " << quote(p.shared_seeds ? "shared" : "per_point") << "\n";
    o << "base_seed = " << p.base_seed << "\n";
    o << "points = " << p.points.size() << "\n";
    o << "runs = " << p.runs.size() << "\n";
    o << "particle_steps = " << exact_double(p.particle_steps) << "  # estimate_cost, all runs\n";
    o << "axes = [\n";
    for (const auto& a : p.axes)
      o << "  { key = " << quote(a.key) << ", variant = " << (a.variant ? "true" : "false")
        << ", values = " << toml_strings(a.labels) << " },\n";
    o << "]\n";
    o << "# one run is one realization of one point; particle_steps is its estimate_cost\n";
    o << "run = [\n";
    for (const auto& r : p.runs)
      o << "  { index = " << r.index << ", point = " << r.point << ", realization = " << r.realization
        << ", dir = " << quote(r.dir) << ", particle_steps = " << exact_double(r.particle_steps) << " },\n";
    o << "]\n";
    for (const auto& pt : p.points) {
      o << "\n[[point]]\n";
      o << "index = " << pt.index << "\n";
      o << "dir = " << quote(pt.dir) << "\n";
      o << "label = " << quote(pt.label) << "\n";
      o << "values = " << toml_strings(pt.values) << "\n";
      o << "seed = " << pt.seed << "\n";
      o << "realizations = " << pt.realizations << "\n";
      o << "taps = " << pt.taps << "  # per realization\n";
      o << "dt = " << exact_double(pt.dt) << "  # s, of the cost estimate\n";
      o << "particle_steps = " << exact_double(pt.particle_steps) << "\n";
      o << "scene_digest = " << quote(pt.scene_digest) << "  # of " << pt.dir << "/scene.toml\n";
      o << "overrides = " << toml_strings(pt.overrides) << "\n";
    }
    return o.str();
  }

 private:
  std::string_view text_;
  std::string src_, base_dir_, base_path_;
  toml::table root_;
  SweepPlan plan_;
  std::vector<Setting> fixed_;
  std::optional<Setting> realizations_;
  std::optional<std::uint64_t> seed_;
  std::set<std::string> set_keys_, axis_names_;
};

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError(path + ": cannot read (" + std::strerror(errno) + ")");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string hostname() {
  char buf[256] = {0};
  if (gethostname(buf, sizeof buf - 1) != 0) return "?";
  return buf;
}

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// The first line where two texts differ, for messages.
std::string first_difference(const std::string& a, const std::string& b) {
  std::istringstream sa(a), sb(b);
  std::string la, lb;
  for (int line = 1;; ++line) {
    const bool ha = static_cast<bool>(std::getline(sa, la)), hb = static_cast<bool>(std::getline(sb, lb));
    if (!ha && !hb) return "they differ only in line endings";
    if (!ha) la = "<end of file>";
    if (!hb) lb = "<end of file>";
    if (la != lb || !ha || !hb) {
      auto cut = [](std::string s) { return s.size() > 100 ? s.substr(0, 100) + "..." : s; };
      return "line " + std::to_string(line) + ": recorded '" + cut(la) + "', now '" + cut(lb) + "'";
    }
  }
}

// Writes `text` to `path` unless the file exists; never replaces one. Returns false (and leaves the
// file alone) when it exists, so that the caller can compare. Concurrent writers of the same text
// (Slurm array elements starting together) all succeed.
bool write_new_file(const std::string& path, const std::string& text) {
  std::error_code ec;
  if (fs::exists(path, ec)) return false;
  const std::string tmp = path + ".tmp." + hostname() + "." + std::to_string(getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw IoError(tmp + ": cannot create (" + std::strerror(errno) + ")");
    out << text;
    out.flush();
    if (!out) throw IoError(tmp + ": write failed (disk full?)");
  }
  if (int fd = ::open(tmp.c_str(), O_RDONLY); fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
  // link() fails with EEXIST instead of replacing, unlike rename().
  const int rc = ::link(tmp.c_str(), path.c_str());
  const int err = errno;
  fs::remove(tmp, ec);
  if (rc == 0) return true;
  if (err == EEXIST) return false;
  if (err == EPERM || err == ENOTSUP || err == EOPNOTSUPP) {  // file systems without hard links
    if (fs::exists(path, ec)) return false;
    write_text_atomically(path, text);
    return true;
  }
  throw IoError(path + ": cannot create (" + std::strerror(err) + ")");
}

void make_dirs(const std::string& d) {
  std::error_code ec;
  fs::create_directories(d, ec);
  if (ec || !fs::is_directory(d, ec)) throw IoError(d + ": cannot create the directory (" + ec.message() + ")");
}

// The root attribute `completed_taps`, or -1 when results.h5 cannot be opened (another process has
// it open for writing: HDF5's file lock).
std::int64_t completed_or_unknown(const std::string& path) {
  try {
    return ResultsFile::completed_taps(path);
  } catch (const IoError&) {
    return -1;
  }
}

std::string code_name(int code) {
  switch (code) {
    case kExitOk: return "ok";
    case kExitBadInput: return "bad input";
    case kExitRuntime: return "simulation failure";
    case kExitIo: return "I/O failure";
    case kExitBusy: return "held by another process";
    default: return "exit " + std::to_string(code);
  }
}

std::string human_duration(double s) {
  if (!std::isfinite(s)) return "unknown";
  char buf[96];
  if (s < 120) std::snprintf(buf, sizeof buf, "%.3g s", s);
  else if (s < 7200) std::snprintf(buf, sizeof buf, "%.3g s (%.3g min)", s, s / 60);
  else if (s < 3 * 86400) std::snprintf(buf, sizeof buf, "%.3g s (%.3g h)", s, s / 3600);
  else if (s < 2 * 365.25 * 86400) std::snprintf(buf, sizeof buf, "%.3g s (%.3g days)", s, s / 86400);
  else std::snprintf(buf, sizeof buf, "%.3g s (%.3g years)", s, s / (365.25 * 86400));
  return buf;
}

// Engine steps of the pours this attempt ran. A run's results.h5 records each tap's steps but not the
// pour's; the final checkpoint's engine step counter covers the last pour and every tap since, so
// the last pour's steps are that counter minus those taps. Earlier pours of the same run (further
// fresh legs) are taken to be as long: exact with one pour, an estimate with several.
double pour_steps_of_attempt(const Scene& scene, const std::string& rundir, const std::vector<TapRecord>& rows,
                             int pours_before) {
  if (rows.empty()) return 0;
  const auto schedule = build_schedule(scene);
  std::vector<std::int64_t> pour_at;  // schedule indices before which a pour happens
  for (std::size_t j = 0; j < schedule.size(); ++j)
    if (j == 0 || (schedule[j].leg != schedule[j - 1].leg && scene.protocol[schedule[j].leg].fresh))
      pour_at.push_back(static_cast<std::int64_t>(j));
  const auto n = static_cast<std::int64_t>(rows.size());
  std::int64_t last_pour = 0;
  int pours = -pours_before;
  for (std::int64_t p : pour_at)
    if (p < n) {
      last_pour = p;
      ++pours;
    }
  if (pours <= 0) return 0;
  try {
    const Checkpoint c = read_latest_checkpoint(rundir, nullptr);
    if (c.completed_taps != n) return 0;
    const auto it = c.engine.ints.find("counters");
    if (it == c.engine.ints.end() || it->second.size() < 2) return 0;
    double since = 0;
    for (std::int64_t i = last_pour; i < n; ++i) since += static_cast<double>(rows[static_cast<std::size_t>(i)].steps);
    const double pour = static_cast<double>(it->second[1]) - since;
    return pour > 0 ? pour * pours : 0;
  } catch (const std::exception&) {
    return 0;
  }
}

std::string attempt_toml(const RunAttempt& a) {
  std::ostringstream o;
  o << "\n[[attempt]]\n";
  o << "run = " << a.run << "\n";
  o << "code = " << a.code << "  # " << code_name(a.code) << "\n";
  o << "how = " << quote(a.how) << "\n";
  o << "message = " << quote(a.message) << "\n";
  o << "taps_before = " << a.taps_before << "\n";
  o << "taps_after = " << a.taps_after << "\n";
  o << "wall_s = " << exact_double(a.wall_s) << "\n";
  o << "particle_steps = " << exact_double(a.particle_steps) << "\n";
  o << "start_unix = " << exact_double(a.start_unix) << "\n";
  o << "end_unix = " << exact_double(a.end_unix) << "\n";
  o << "threads = " << a.threads << "\n";
  o << "rank = " << a.rank << "\n";
  o << "host = " << quote(a.host) << "\n";
  return o.str();
}

// Holds an exclusive flock on a file for its lifetime; the kernel drops it when the process dies.
class RunLock {
 public:
  explicit RunLock(const std::string& path) {
    fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) throw IoError(path + ": cannot open the run lock (" + std::strerror(errno) + ")");
    held_ = ::flock(fd_, LOCK_EX | LOCK_NB) == 0;
    if (held_) {
      const std::string who = hostname() + " " + std::to_string(getpid()) + "\n";
      if (::ftruncate(fd_, 0) == 0) (void)!::write(fd_, who.data(), who.size());
    }
  }
  ~RunLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  RunLock(const RunLock&) = delete;
  RunLock& operator=(const RunLock&) = delete;
  bool held() const { return held_; }

 private:
  int fd_ = -1;
  bool held_ = false;
};

}  // namespace

double scene_time_step(const Scene& s) {
  if (s.dt > 0) return s.dt;
  return derive_time_step(min_diameter(s) / 2, max_diameter(s) / 2, s.grain, s.wall, impact_speed_bound(s)).dt;
}

SweepPlan parse_sweep(std::string_view text, const std::string& source_name, const std::string& base_dir) {
  return SweepReader(text, source_name, base_dir).read();
}

SweepPlan load_sweep(const std::string& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw InputError(path + ": cannot read the sweep file (no such regular file)");
  std::string text;
  try {
    text = read_file(path);
  } catch (const IoError& e) {
    throw InputError(std::string(e.what()));
  }
  const std::string dir = fs::path(path).parent_path().string();
  return parse_sweep(text, path, dir.empty() ? "." : dir);
}

std::string sweep_plan_report(const SweepPlan& p) {
  std::ostringstream o;
  o << p.plan_toml;
  o << "\n# ---- runs (tapdem sweep plan) ----\n";
  o << "# sweep " << p.name << ": base scene " << p.base_scene << ", " << p.axes.size()
    << (p.axes.size() == 1 ? " axis" : " axes");
  for (const auto& a : p.axes) o << (&a == &p.axes.front() ? ": " : ", ") << a.key << " (" << a.labels.size() << ")";
  o << "; " << p.points.size() << " points, " << p.runs.size() << " runs\n";
  o << "#  run  point  realization  seed                 estimated particle-steps  dir          point\n";
  for (const auto& r : p.runs) {
    const SweepPoint& pt = p.points[static_cast<std::size_t>(r.point)];
    char buf[160];
    std::snprintf(buf, sizeof buf, "# %4d  %5d  %11d  %-19llu  %24s  %-11s  ", r.index, r.point, r.realization,
                  static_cast<unsigned long long>(pt.seed), g(r.particle_steps).c_str(), r.dir.c_str());
    o << buf << pt.label << "\n";
  }
  o << "# total: " << p.runs.size() << " runs, " << g(p.particle_steps) << " particle-steps (estimate_cost, "
    << "docs/scenes.md); on one H100 at the " << g(kH100TargetRate, 2)
    << " particle-steps/s target of the performance work (not a measurement): "
    << human_duration(p.particle_steps / kH100TargetRate) << "\n";
  return o.str();
}

void record_sweep_dir(const SweepPlan& plan, const std::string& dir) {
  if (dir.empty()) throw InputError("--out = '': must name a sweep directory");
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec))
    throw InputError("--out = " + dir + ": exists and is not a directory");
  const fs::path d(dir);
  if (fs::is_directory(dir, ec) && !fs::is_empty(dir, ec) && !fs::exists(d / "sweep.toml", ec))
    throw InputError("--out = " + dir + ": exists, is not empty and holds no sweep.toml, so it is not a sweep "
                     "directory; give a new or empty directory");
  make_dirs(dir);
  const std::string sweep = (d / "sweep.toml").string();
  if (!write_new_file(sweep, plan.sweep_text)) {
    const std::string old = read_file(sweep);
    if (old != plan.sweep_text)
      throw InputError("--out = " + dir + ": this sweep directory was made from another sweep file (" + sweep +
                       " differs, " + first_difference(old, plan.sweep_text) +
                       "); give a new --out, or the sweep file it was made from");
  }
  const std::string planf = (d / "plan.toml").string();
  if (!write_new_file(planf, plan.plan_toml)) {
    const std::string old = read_file(planf);
    if (old != plan.plan_toml)
      throw InputError("--out = " + dir + ": the sweep file is the one this directory was made from, but it now "
                       "expands to another plan (was the base scene " + plan.base_scene + " or tapdem changed?): " +
                       planf + " " + first_difference(old, plan.plan_toml) + "; give a new --out");
  }
  for (const SweepPoint& pt : plan.points) {
    make_dirs((d / pt.dir).string());
    const std::string sf = (d / pt.dir / "scene.toml").string();
    if (!write_new_file(sf, pt.scene_toml) && read_file(sf) != pt.scene_toml)
      throw InputError("--out = " + dir + ": " + sf + " differs from the scene of point " + std::to_string(pt.index) +
                       " (edited by hand?); give a new --out");
  }
  make_dirs((d / "status").string());
  make_dirs((d / "logs").string());
}

SweepPlan read_sweep_dir(const std::string& dir) {
  const fs::path d(dir);
  const std::string planf = (d / "plan.toml").string();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw InputError("DIR = " + dir + ": no such directory");
  if (!fs::exists(planf, ec))
    throw InputError("DIR = " + dir + ": holds no plan.toml (not a sweep directory made by `tapdem sweep run`)");
  SweepPlan p;
  p.plan_toml = read_file(planf);
  toml::table t;
  try {
    check_toml_text(p.plan_toml, planf);
    t = toml::parse(p.plan_toml, std::string_view(planf));
  } catch (const toml::parse_error& e) {
    throw IoError(planf + ":" + std::to_string(e.source().begin.line) + ": malformed plan (" +
                  std::string(e.description()) + ")");
  }
  auto bad = [&](const std::string& what) -> IoError { return IoError(planf + ": " + what); };
  if (t["format"].value_or(std::string()) != kSweepPlanFormat) throw bad("not a tapdem sweep plan");
  if (t["format_version"].value_or(std::int64_t{0}) != kSweepFormatVersion) throw bad("another format version");
  p.name = t["name"].value_or(std::string());
  p.description = t["description"].value_or(std::string());
  p.base_scene = t["base_scene"].value_or(std::string());
  p.sweep_digest = t["sweep_digest"].value_or(std::string());
  p.shared_seeds = t["seeds"].value_or(std::string()) == "shared";
  p.base_seed = static_cast<std::uint64_t>(t["base_seed"].value_or(std::int64_t{0}));
  p.particle_steps = t["particle_steps"].value_or(0.0);
  if (auto sf = d / "sweep.toml"; fs::exists(sf, ec)) p.sweep_text = read_file(sf.string());
  if (const toml::array* axes = t["axes"].as_array())
    for (const auto& a : *axes) {
      const toml::table* at = a.as_table();
      if (!at) throw bad("axes: not a table");
      SweepAxis ax;
      ax.key = (*at)["key"].value_or(std::string());
      ax.variant = (*at)["variant"].value_or(false);
      if (const toml::array* v = (*at)["values"].as_array())
        for (const auto& x : *v) ax.labels.push_back(x.value_or(std::string()));
      p.axes.push_back(std::move(ax));
    }
  if (const toml::array* pts = t["point"].as_array())
    for (const auto& x : *pts) {
      const toml::table* pt = x.as_table();
      if (!pt) throw bad("point: not a table");
      SweepPoint s;
      s.index = static_cast<int>((*pt)["index"].value_or(std::int64_t{-1}));
      s.dir = (*pt)["dir"].value_or(std::string());
      s.label = (*pt)["label"].value_or(std::string());
      if (const toml::array* v = (*pt)["values"].as_array())
        for (const auto& y : *v) s.values.push_back(y.value_or(std::string()));
      if (const toml::array* v = (*pt)["overrides"].as_array())
        for (const auto& y : *v) s.overrides.push_back(y.value_or(std::string()));
      s.seed = static_cast<std::uint64_t>((*pt)["seed"].value_or(std::int64_t{0}));
      s.realizations = static_cast<int>((*pt)["realizations"].value_or(std::int64_t{0}));
      s.taps = (*pt)["taps"].value_or(std::int64_t{0});
      s.dt = (*pt)["dt"].value_or(0.0);
      s.particle_steps = (*pt)["particle_steps"].value_or(0.0);
      s.scene_digest = (*pt)["scene_digest"].value_or(std::string());
      if (s.index != static_cast<int>(p.points.size()) || s.dir.empty()) throw bad("points out of order");
      const std::string sf = (d / s.dir / "scene.toml").string();
      if (!fs::exists(sf, ec)) throw bad("point " + std::to_string(s.index) + ": " + sf + " is missing");
      s.scene_toml = read_file(sf);
      if (fnv1a_hex(s.scene_toml) != s.scene_digest)
        throw IoError(sf + ": does not match scene_digest " + s.scene_digest + " in " + planf + " (edited by hand?)");
      // Parsed by execute_run for its one point: a run of a large sweep need not parse them all.
      p.points.push_back(std::move(s));
    }
  if (const toml::array* runs = t["run"].as_array())
    for (const auto& x : *runs) {
      const toml::table* rt = x.as_table();
      if (!rt) throw bad("run: not a table");
      SweepRun r;
      r.index = static_cast<int>((*rt)["index"].value_or(std::int64_t{-1}));
      r.point = static_cast<int>((*rt)["point"].value_or(std::int64_t{-1}));
      r.realization = static_cast<int>((*rt)["realization"].value_or(std::int64_t{-1}));
      r.dir = (*rt)["dir"].value_or(std::string());
      r.particle_steps = (*rt)["particle_steps"].value_or(0.0);
      if (r.index != static_cast<int>(p.runs.size()) || r.point < 0 ||
          r.point >= static_cast<int>(p.points.size()) || r.realization < 0 || r.dir.empty())
        throw bad("run " + std::to_string(p.runs.size()) + ": inconsistent entry");
      p.runs.push_back(std::move(r));
    }
  return p;
}

std::string run_dir_path(const std::string& dir, const SweepRun& run) { return (fs::path(dir) / run.dir).string(); }
std::string status_path(const std::string& dir, int run) {
  return (fs::path(dir) / "status" / ("run-" + padded(run) + ".toml")).string();
}
std::string log_path(const std::string& dir, int run) {
  return (fs::path(dir) / "logs" / ("run-" + padded(run) + ".log")).string();
}

RunProgress run_progress(const SweepPlan& plan, const std::string& dir, int run) {
  const SweepRun& r = plan.runs.at(static_cast<std::size_t>(run));
  const SweepPoint& pt = plan.points.at(static_cast<std::size_t>(r.point));
  RunProgress p;
  p.total_taps = pt.taps;
  const std::string rd = run_dir_path(dir, r);
  std::error_code ec;
  if (!fs::is_directory(rd, ec) || fs::is_empty(rd, ec)) return p;
  const std::string h5 = ResultsFile::file_path(rd);
  if (!fs::exists(h5, ec)) {
    p.state = RunState::restart;
    return p;
  }
  p.completed_taps = completed_or_unknown(h5);
  const bool checkpoints = !list_checkpoints(rd).empty();
  // Unreadable: being written by another process (its run lock will tell), or cut off while it was
  // being created, before the first checkpoint, so there is nothing to continue from.
  if (p.completed_taps < 0) p.state = checkpoints ? RunState::resumable : RunState::restart;
  else if (p.completed_taps >= p.total_taps) p.state = RunState::complete;
  else p.state = checkpoints ? RunState::resumable : RunState::restart;
  return p;
}

std::vector<RunAttempt> read_run_status(const std::string& dir, int run) {
  std::vector<RunAttempt> out;
  const std::string path = status_path(dir, run);
  std::error_code ec;
  if (!fs::exists(path, ec)) return out;
  toml::table t;
  try {
    const std::string text = read_file(path);
    check_toml_text(text, path);
    t = toml::parse(text, std::string_view(path));
  } catch (const toml::parse_error& e) {
    throw IoError(path + ": malformed status file (" + std::string(e.description()) + ")");
  }
  if (const toml::array* a = t["attempt"].as_array())
    for (const auto& x : *a) {
      const toml::table* at = x.as_table();
      if (!at) continue;
      RunAttempt r;
      r.run = static_cast<int>((*at)["run"].value_or(std::int64_t{-1}));
      r.code = static_cast<int>((*at)["code"].value_or(std::int64_t{1}));
      r.how = (*at)["how"].value_or(std::string());
      r.message = (*at)["message"].value_or(std::string());
      r.taps_before = (*at)["taps_before"].value_or(std::int64_t{0});
      r.taps_after = (*at)["taps_after"].value_or(std::int64_t{0});
      r.wall_s = (*at)["wall_s"].value_or(0.0);
      r.particle_steps = (*at)["particle_steps"].value_or(0.0);
      r.start_unix = (*at)["start_unix"].value_or(0.0);
      r.end_unix = (*at)["end_unix"].value_or(0.0);
      r.threads = static_cast<int>((*at)["threads"].value_or(std::int64_t{0}));
      r.rank = static_cast<int>((*at)["rank"].value_or(std::int64_t{0}));
      r.host = (*at)["host"].value_or(std::string());
      out.push_back(std::move(r));
    }
  return out;
}

RunAttempt execute_run(const SweepPlan& plan, const std::string& dir, int run, const ExecOptions& opt) {
  if (run < 0 || run >= static_cast<int>(plan.runs.size()))
    throw InputError("run " + std::to_string(run) + ": must be in [0, " + std::to_string(plan.runs.size()) + ")");
  const SweepRun& r = plan.runs[static_cast<std::size_t>(run)];
  SweepPoint pt = plan.points[static_cast<std::size_t>(r.point)];
  pt.scene = parse_scene(pt.scene_toml, (fs::path(dir) / pt.dir / "scene.toml").string(), {});
  const std::string rd = run_dir_path(dir, r);
  RunAttempt a;
  a.run = run;
  a.rank = opt.rank;
  a.host = hostname();
  a.threads = opt.threads;
  make_dirs((fs::path(dir) / "status").string());
  RunLock lock(status_path(dir, run) + ".lock");
  if (!lock.held()) {
    a.code = kExitBusy;
    a.how = "busy";
    a.message = "run " + std::to_string(run) + " (" + r.dir + ") is being run by another process (" +
                status_path(dir, run) + ".lock)";
    return a;
  }
  const auto t0 = std::chrono::steady_clock::now();
  a.start_unix = unix_now();
  int pours_before = 0;
  try {
    const RunProgress pr = run_progress(plan, dir, run);
    a.taps_before = std::max<std::int64_t>(0, pr.completed_taps);
    if (pr.state == RunState::resumable) {
      // resume_run continues from this checkpoint: the taps and pours after it are this attempt's.
      const Checkpoint c = read_latest_checkpoint(rd, nullptr);
      a.taps_before = c.completed_taps;
      if (auto it = c.ints.find("pours"); it != c.ints.end() && !it->second.empty())
        pours_before = static_cast<int>(it->second[0]);
    }
    std::error_code ec;
    // A run directory is only ever continued with the scene it was started with.
    if (const fs::path sf = fs::path(rd) / "scene.toml"; pr.state != RunState::absent && fs::exists(sf, ec)) {
      if (read_file(sf.string()) != pt.scene_toml)
        throw InputError(rd + ": its scene.toml is not the scene of point " + std::to_string(pt.index) +
                         " in the plan; move the directory away to run it again");
    }
    RunOptions o;
    o.out_dir = rd;
    o.threads = opt.threads;
    o.realization = r.realization;
    o.progress = opt.progress;
    switch (pr.state) {
      case RunState::complete:
        a.how = "complete";
        break;
      case RunState::absent:
        a.how = "fresh";
        a.code = run_scene(pt.scene, o);
        break;
      case RunState::restart: {
        // Nothing to continue from (killed before the first checkpoint, or checkpoints switched
        // off); taps that were recorded are kept aside, never deleted.
        a.how = "restarted";
        const std::string h5 = ResultsFile::file_path(rd);
        if (fs::exists(h5, ec) && completed_or_unknown(h5) != 0) {  // rows, or unreadable: keep it
          for (int k = 1;; ++k) {
            const fs::path aside = fs::path(rd) / ("results-abandoned-" + std::to_string(k) + ".h5");
            if (!fs::exists(aside, ec)) {
              fs::rename(h5, aside, ec);
              if (ec) throw IoError(h5 + ": cannot move aside to " + aside.string() + " (" + ec.message() + ")");
              break;
            }
          }
        }
        a.taps_before = 0;
        o.overwrite = true;
        a.code = run_scene(pt.scene, o);
        break;
      }
      case RunState::resumable:
        a.how = "resumed";
        a.code = resume_run(rd, o);
        break;
    }
  } catch (const InputError& e) {
    a.code = kExitBadInput;
    a.message = e.what();
  } catch (const RuntimeFailure& e) {
    a.code = kExitRuntime;
    a.message = e.what();
  } catch (const IoError& e) {
    a.code = kExitIo;
    a.message = e.what();
  } catch (const std::exception& e) {
    a.code = 1;
    a.message = e.what();
  }
  a.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  a.end_unix = unix_now();
  try {
    const std::string h5 = ResultsFile::file_path(rd);
    std::error_code ec;
    if (fs::exists(h5, ec) && a.how != "complete") {
      const auto rows = ResultsFile::read_taps(h5);
      a.taps_after = static_cast<std::int64_t>(rows.size());
      double steps = 0;
      for (std::size_t i = static_cast<std::size_t>(std::min<std::int64_t>(a.taps_before, a.taps_after)); i < rows.size(); ++i)
        steps += static_cast<double>(rows[i].steps);
      steps += pour_steps_of_attempt(pt.scene, rd, rows, a.how == "resumed" ? pours_before : 0);
      a.particle_steps = steps * static_cast<double>(pt.scene.count);
    } else {
      a.taps_after = a.taps_before;
    }
  } catch (const std::exception& e) {
    if (a.code == 0) {
      a.code = kExitIo;
      a.message = e.what();
    }
  }
  // Every finished attempt is appended; earlier ones stay as they were written.
  const bool had_success = [&] {
    for (const auto& old : read_run_status(dir, run))
      if (old.code == 0) return true;
    return false;
  }();
  if (!(a.how == "complete" && had_success)) {
    std::string text;
    std::error_code ec;
    const std::string sp = status_path(dir, run);
    if (fs::exists(sp, ec)) text = read_file(sp);
    else
      text = "# tapdem sweep: the attempts at run " + std::to_string(run) + " (" + r.dir + ", point " +
             std::to_string(pt.index) + ": " + pt.label + "), appended by the process that ran each.\n";
    write_text_atomically(sp, text + attempt_toml(a));
  }
  return a;
}

std::vector<int> parse_run_list(const std::string& text, int n_runs, const std::string& option) {
  std::vector<int> out;
  std::set<int> seen;
  std::stringstream ss(text);
  std::string item;
  auto fail = [&](const std::string& why) -> InputError {
    return InputError(option + " = " + text + ": " + why + " (a list of run indices in [0, " +
                      std::to_string(n_runs) + "), e.g. 3,5,7-9)");
  };
  auto number = [&](const std::string& s) {
    int v = -1;
    const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || r.ec != std::errc() || r.ptr != s.data() + s.size()) throw fail("'" + s + "' is not a run index");
    if (v < 0 || v >= n_runs) throw fail("run " + s + " does not exist");
    return v;
  };
  while (std::getline(ss, item, ',')) {
    if (item.empty()) throw fail("empty entry");
    const auto dash = item.find('-');
    const int lo = number(dash == std::string::npos ? item : item.substr(0, dash));
    const int hi = dash == std::string::npos ? lo : number(item.substr(dash + 1));
    if (hi < lo) throw fail("range " + item + " runs backwards");
    for (int i = lo; i <= hi; ++i)
      if (seen.insert(i).second) out.push_back(i);
  }
  if (out.empty()) throw fail("no run given");
  return out;
}

Throughput throughput_of(const SweepPlan& plan, const std::vector<RunAttempt>& attempts, double wall_s,
                         const std::string& wall_what) {
  Throughput t;
  t.wall_s = wall_s;
  t.wall_what = wall_what;
  std::set<int> runs;
  for (const RunAttempt& a : attempts) {
    if (a.code != 0 || a.how == "complete" || a.particle_steps <= 0) continue;
    t.particle_steps += a.particle_steps;
    if (a.wall_s > 0) t.run_rates.push_back(a.particle_steps / a.wall_s);
    if (runs.insert(a.run).second && a.run >= 0 && a.run < static_cast<int>(plan.runs.size()))
      t.estimated_particle_steps += plan.runs[static_cast<std::size_t>(a.run)].particle_steps;
  }
  t.runs = static_cast<int>(runs.size());
  return t;
}

std::string throughput_summary(const Throughput& t, const Scene& paper) {
  std::ostringstream o;
  o << "throughput: " << t.runs << " runs, " << g(t.particle_steps) << " particle-steps measured in "
    << human_duration(t.wall_s) << " wall (" << t.wall_what << ")";
  if (t.estimated_particle_steps > 0)
    o << "; estimate_cost of these runs " << g(t.estimated_particle_steps) << " (measured/estimated "
      << g(t.particle_steps / t.estimated_particle_steps, 3) << ")";
  o << "\n";
  if (t.run_rates.empty() || t.wall_s <= 0 || t.particle_steps <= 0) {
    o << "  no run was simulated here, so there is no rate to extrapolate from\n";
    return o.str();
  }
  auto r = t.run_rates;
  std::sort(r.begin(), r.end());
  const double median = r.size() % 2 ? r[r.size() / 2] : 0.5 * (r[r.size() / 2 - 1] + r[r.size() / 2]);
  const double total = t.particle_steps / t.wall_s;
  o << "  per run: " << g(median, 3) << " particle-steps/s median (min " << g(r.front(), 3) << ", max "
    << g(r.back(), 3) << ", " << r.size() << " attempts)\n";
  o << "  in total: " << g(total, 3) << " particle-steps/s\n";
  const double dt = scene_time_step(paper);
  const double ps = estimate_cost(paper, dt).particle_steps;
  o << "paper data set (scenes/paper.toml: " << paper.realizations << " realizations x " << paper.protocol.size()
    << " protocols of " << paper.count << " grains): " << g(ps, 3) << " particle-steps (estimate_cost)\n";
  const double here = ps / total, h100 = ps / kH100TargetRate;
  o << "  this machine at the measured " << g(total, 3) << " particle-steps/s: " << human_duration(here) << "\n";
  o << "  one H100 at " << g(kH100TargetRate, 2) << " particle-steps/s, the target of the performance work "
    << "(not a measurement): " << human_duration(h100) << "\n";
  // Runs are independent, so K nodes divide the time by K, as long as there are runs for every node:
  // paper.toml as one scene has one run per realization (all four protocols), and a run is never split.
  const int R = std::max(1, paper.realizations);
  o << "  on K nodes (linear in K; paper.toml's " << R << " runs, one per realization, are the limit):";
  for (int k : {4, 16, 64}) {
    o << "\n    K = " << k << ": " << human_duration(here / k) << " like this machine, " << human_duration(h100 / k)
      << " with one H100 each";
    if (k > R)
      o << " (but no less than one run: " << human_duration(here / R) << ", " << human_duration(h100 / R) << ")";
  }
  o << "\n  (the rate per particle was measured on this sweep's piles; a 60000-grain pile's may differ)\n";
  return o.str();
}

namespace {

// Paths inside an analysis made relative to the sweep directory, so the aggregate does not depend
// on where the sweep ran.
std::string relative_text(std::string s, const std::vector<std::string>& prefixes) {
  for (const auto& p : prefixes) {
    if (p.empty()) continue;
    for (std::size_t at = s.find(p); at != std::string::npos; at = s.find(p, at)) s.erase(at, p.size());
  }
  return s;
}

void copy_tree_into(const std::string& src_path, hid_t dst_parent, const std::string& name) {
  h5::File src = h5::open_file(src_path, false);
  h5::Plist ocpl(H5Pcreate(H5P_OBJECT_COPY));
  if (H5Ocopy(src.get(), "/", dst_parent, name.c_str(), ocpl.get(), H5P_DEFAULT) < 0)
    h5::fail(src_path, "/", "cannot copy into the aggregate");
}

}  // namespace

AggregateResult aggregate_sweep(const std::string& dir, const AggregateOptions& opt) {
  const SweepPlan plan = read_sweep_dir(dir);
  AggregateResult res;
  const fs::path d(dir);
  std::error_code ec;
  const std::string canon = fs::weakly_canonical(fs::absolute(dir), ec).string();
  const std::vector<std::string> prefixes{canon + "/", fs::absolute(dir).lexically_normal().string() + "/", dir + "/"};
  // Every point's runs must be finished (or, with partial, have at least one tap) before anything is written.
  std::vector<std::vector<int>> included(plan.points.size());
  std::vector<std::string> unfinished;
  for (const SweepRun& r : plan.runs) {
    const RunProgress p = run_progress(plan, dir, r.index);
    if (p.state == RunState::complete) included[static_cast<std::size_t>(r.point)].push_back(r.index);
    else if (opt.partial && p.completed_taps > 0) included[static_cast<std::size_t>(r.point)].push_back(r.index);
    else
      unfinished.push_back("run " + std::to_string(r.index) + " (" + r.dir + ": " +
                           (p.completed_taps < 0 ? std::string("being written") : std::to_string(p.completed_taps) +
                                                                                      " of " + std::to_string(p.total_taps) + " taps") +
                           ")");
  }
  if (!unfinished.empty() && !opt.partial)
    throw InputError("DIR = " + dir + ": " + std::to_string(unfinished.size()) + " of " +
                     std::to_string(plan.runs.size()) + " runs are not finished: " + join(unfinished, ", ") +
                     "; finish them with `tapdem sweep run SWEEP --out " + dir +
                     "` (it resumes them), or pass --partial to aggregate the finished taps");
  for (const auto& u : unfinished) res.warnings.push_back("left out: " + u);

  const std::string tmpdir = (d / ".aggregate-tmp").string();
  fs::remove_all(tmpdir, ec);
  make_dirs(tmpdir);
  std::vector<std::pair<int, std::string>> copies;  // point, relative analysis file
  for (const SweepPoint& pt : plan.points) {
    const auto& runs = included[static_cast<std::size_t>(pt.index)];
    if (runs.empty()) {
      res.warnings.push_back("point " + std::to_string(pt.index) + " (" + pt.label + "): no finished run, left out");
      continue;
    }
    AnalyzeOptions o;
    for (int i : runs) o.run_dirs.push_back(run_dir_path(dir, plan.runs[static_cast<std::size_t>(i)]));
    o.out = (d / pt.dir / "analysis.h5").string();
    Analysis a = analyze_runs(o);
    write_analysis_h5(a, o.out);
    write_text_atomically((d / pt.dir / "summary.csv").string(), summary_csv(a));
    write_text_atomically((d / pt.dir / "summary.md").string(), summary_md(a));
    res.point_files.push_back(o.out);
    for (auto& s : a.sources) s = relative_text(s, prefixes);
    for (auto& s : a.missing_legs) s = relative_text(s, prefixes);
    for (auto& s : a.warnings) s = relative_text(s, prefixes);
    const std::string rel = (fs::path(tmpdir) / (pt.dir + ".h5")).string();
    write_analysis_h5(a, rel);
    copies.emplace_back(pt.index, rel);
    for (const auto& w : a.warnings) res.warnings.push_back(pt.dir + ": " + w);
  }

  res.path = (d / "aggregate.h5").string();
  const std::string tmp = res.path + ".tmp";
  fs::remove(tmp, ec);
  {
    h5::File f = h5::create_file(tmp, false);
    const hid_t root = f.get();
    h5::write_attr(root, "format", std::string(kSweepAggregateFormat));
    h5::write_attr<std::int64_t>(root, "format_version", kSweepFormatVersion);
    h5::write_attr(root, "tapdem_version", std::string(kTapdemVersion));
    h5::write_attr(root, "name", plan.name);
    h5::write_attr(root, "description", plan.description);
    h5::write_attr(root, "base_scene", plan.base_scene);
    h5::write_attr(root, "sweep", plan.sweep_text);
    h5::write_attr(root, "sweep_digest", plan.sweep_digest);
    h5::write_attr(root, "plan", plan.plan_toml);
    std::vector<std::string> keys;
    for (const auto& ax : plan.axes) keys.push_back(ax.key);
    h5::write_attr(root, "axes", join(keys, "\n"));
    h5::write_attr<std::int64_t>(root, "n_points", static_cast<std::int64_t>(plan.points.size()));
    h5::write_attr<std::int64_t>(root, "n_runs", static_cast<std::int64_t>(plan.runs.size()));
    h5::write_attr<std::int64_t>(root, "partial", unfinished.empty() ? 0 : 1);
    h5::Group points = h5::create_group(root, "points");
    for (const auto& [p, file] : copies) {
      const SweepPoint& pt = plan.points[static_cast<std::size_t>(p)];
      copy_tree_into(file, points.get(), pt.dir);
      h5::Group g = h5::open_group(points.get(), pt.dir);
      h5::write_attr<std::int64_t>(g.get(), "point", pt.index);
      h5::write_attr(g.get(), "label", pt.label);
      h5::write_attr(g.get(), "values", join(pt.values, "\n"));
      h5::write_attr<std::int64_t>(g.get(), "seed", static_cast<std::int64_t>(pt.seed));
      h5::write_attr<std::int64_t>(g.get(), "realizations_planned", pt.realizations);
      std::vector<std::string> rels;
      for (int i : included[static_cast<std::size_t>(p)]) rels.push_back(plan.runs[static_cast<std::size_t>(i)].dir);
      h5::write_attr(g.get(), "runs", join(rels, "\n"));
      h5::write_attr<std::int64_t>(g.get(), "n_runs", static_cast<std::int64_t>(rels.size()));
      h5::write_attr(g.get(), "overrides", join(pt.overrides, "\n"));
      h5::write_attr(g.get(), "scene", pt.scene_toml);
    }
  }
  fs::rename(tmp, res.path, ec);
  if (ec) throw IoError(res.path + ": cannot replace with " + tmp + " (" + ec.message() + ")");
  fs::remove_all(tmpdir, ec);
  for (const SweepRun& r : plan.runs)
    for (auto& a : read_run_status(dir, r.index)) res.attempts.push_back(std::move(a));
  return res;
}

std::string slurm_script(const SweepPlan& plan, const SlurmOptions& opt) {
  const int per = std::max(1, opt.per_task);
  const int n = static_cast<int>(plan.runs.size());
  const int elements = (n + per - 1) / per;
  // The costliest element bounds --time: its estimate at the assumed rate, doubled, at least 10 min.
  double worst = 0;
  for (int e = 0; e < elements; ++e) {
    double c = 0;
    for (int i = e * per; i < std::min(n, (e + 1) * per); ++i) c += plan.runs[static_cast<std::size_t>(i)].particle_steps;
    worst = std::max(worst, c);
  }
  const double rate = opt.rate > 0 ? opt.rate : 4e6 * std::max(1, opt.threads);
  std::string time = opt.time;
  if (time.empty()) {
    const double s = std::max(600.0, 2 * worst / rate);
    const long m = static_cast<long>(std::ceil(s / 60));
    char buf[48];
    std::snprintf(buf, sizeof buf, "%ld-%02ld:%02ld:00", m / 1440, (m % 1440) / 60, m % 60);
    time = buf;
  }
  std::ostringstream o;
  o << "#!/bin/bash\n";
  o << "# Slurm job array for the tapdem sweep '" << plan.name << "' (written by `tapdem sweep emit-slurm`,\n";
  o << "# docs/cluster.md): " << n << " runs (" << plan.points.size() << " points), " << elements
    << " array elements of up to " << per << " runs each.\n";
  o << "# Estimated cost: " << g(plan.particle_steps) << " particle-steps in all, " << g(worst)
    << " for the costliest element; --time assumes " << g(rate, 3) << " particle-steps/s per element, doubled.\n";
  o << "# Submit:    sbatch " << "THIS_FILE\n";
  o << "# Resume:    sbatch THIS_FILE again (finished runs are skipped, interrupted ones resume at their last tap)\n";
  o << "# Aggregate: " << opt.tapdem << " sweep aggregate " << opt.out_dir << "\n";
  o << "#SBATCH --job-name=tapdem-" << plan.name << "\n";
  o << "#SBATCH --array=0-" << elements - 1;
  if (opt.max_parallel > 0) o << "%" << opt.max_parallel;
  o << "\n";
  o << "#SBATCH --ntasks=1\n";
  o << "#SBATCH --cpus-per-task=" << std::max(1, opt.threads) << "\n";
  o << "#SBATCH --time=" << time << "\n";
  o << "#SBATCH --output=tapdem-" << plan.name << "-%A_%a.out\n";
  if (!opt.partition.empty()) o << "#SBATCH --partition=" << opt.partition << "\n";
  if (!opt.account.empty()) o << "#SBATCH --account=" << opt.account << "\n";
  o << "set -euo pipefail\n";
  o << "TAPDEM=${TAPDEM:-" << opt.tapdem << "}\n";
  o << "SWEEP=" << opt.sweep_path << "\n";
  o << "OUT=" << opt.out_dir << "\n";
  o << "PER_TASK=" << per << "\n";
  o << "RUNS=" << n << "\n";
  o << "first=$(( SLURM_ARRAY_TASK_ID * PER_TASK ))\n";
  o << "last=$(( first + PER_TASK - 1 ))\n";
  o << "if (( last >= RUNS )); then last=$(( RUNS - 1 )); fi\n";
  o << "export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}\n";
  o << "# One process per element; its runs go one after the other into $OUT/pNNNN/rNNNN.\n";
  o << "exec \"$TAPDEM\" sweep run \"$SWEEP\" --out \"$OUT\" --only \"${first}-${last}\" --jobs 1 "
       "--threads \"$OMP_NUM_THREADS\" --no-mpi\n";
  return o.str();
}

}  // namespace tapdem
