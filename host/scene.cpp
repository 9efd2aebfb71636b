// Reads, validates and writes scenes; every key, unit, default and rule is listed in docs/scenes.md.
// Errors name where the value came from (FILE:LINE, or the --set that supplied it).
#include "host/scene.hpp"

#include <toml++/toml.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <optional>
#include <sstream>

#include "host/errors.hpp"
#include "host/protocol.hpp"

namespace tapdem {

namespace {

using Keys = std::vector<std::string_view>;

const Keys kMaterialKeys = {"young", "poisson", "restitution", "friction", "density"};
const Keys kSettleKeys = {"kind", "threshold", "unit", "max_time", "check_interval", "consecutive"};
const Keys kLegCommon = {"kind", "name", "pile"};
const Keys kLegFixed = {"taps", "amplitude", "gamma", "discard"};
const Keys kLegContinuous = {"amplitude_start", "gamma_start", "amplitude_end", "gamma_end",
                             "delta_amplitude", "delta_gamma"};
const Keys kLegStepwise = {"amplitude_start", "gamma_start",     "amplitude_end",
                           "gamma_end",       "delta_amplitude", "delta_gamma",
                           "taps_per_step",   "discard",         "delta_steps",
                           "delta_amplitude_2", "delta_gamma_2", "reverse"};

struct TableKeys {
  std::string_view path;
  Keys keys;
};

// Every table and its keys, so that a key in the wrong table can be pointed to the right one.
const std::vector<TableKeys>& schema() {
  static const std::vector<TableKeys> s = {
      {"",
       {"scene", "provenance", "run", "container", "grains", "tap", "settle", "pour", "protocol",
        "output", "analysis", "engine"}},
      {"scene", {"name", "description", "gravity"}},
      {"provenance", {"source", "overrides"}},
      {"run", {"realizations", "seed"}},
      {"container", {"diameter", "height", "lid", "wall"}},
      {"container.wall", kMaterialKeys},
      {"grains", {"count", "diameters", "fractions", "material"}},
      {"grains.material", kMaterialKeys},
      {"tap", {"omega", "period"}},
      {"settle", kSettleKeys},
      {"pour", {"z_min", "packing", "settle"}},
      {"pour.settle", kSettleKeys},
      {"protocol", {"leg"}},
      {"protocol.leg.N", [] {
         Keys k = kLegCommon;
         for (const Keys* part : {&kLegFixed, &kLegContinuous, &kLegStepwise})
           for (auto key : *part)
             if (std::find(k.begin(), k.end(), key) == k.end()) k.push_back(key);
         return k;
       }()},
      {"output",
       {"frames_every", "frames_last", "trace_every", "trace_taps", "trace_interval",
        "checkpoint_every"}},
      {"analysis", {"layers", "z_min", "z_max", "wall_band"}},
      {"engine",
       {"dt", "dt_override", "skin", "liggghts_tangential", "energy_ledger", "reorder_every",
        "balance_threads", "guard_every", "guard_max_overlap", "guard_speed_factor", "use_device"}},
  };
  return s;
}

const Keys& keys_of(std::string_view path) {
  for (const auto& t : schema())
    if (t.path == path) return t.keys;
  static const Keys none;
  return none;
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diag = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t up = row[j];
      const bool same = std::tolower(static_cast<unsigned char>(a[i - 1])) ==
                        std::tolower(static_cast<unsigned char>(b[j - 1]));
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (same ? 0 : 1)});
      diag = up;
    }
  }
  return row[b.size()];
}

std::string join(const Keys& keys) {
  std::string out;
  for (auto k : keys) out += (out.empty() ? "" : ", ") + std::string(k);
  return out;
}

std::string quote(std::string_view v, std::size_t limit = std::string::npos) {
  std::string out = "\"";
  std::size_t n = v.size();
  bool cut = false;
  if (n > limit) {
    n = limit;
    // Never split a UTF-8 sequence when shortening a value for a message.
    while (n > 0 && (static_cast<unsigned char>(v[n]) & 0xC0) == 0x80) --n;
    cut = true;
  }
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char c = static_cast<unsigned char>(v[i]);
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\t': out += "\\t"; break;
      case '\r': out += "\\r"; break;
      default:
        if (c < 0x20 || c == 0x7F) {
          static const char* hex = "0123456789ABCDEF";
          out += "\\u00";
          out += hex[c >> 4];
          out += hex[c & 15];
        } else {
          out += static_cast<char>(c);
        }
    }
  }
  out += cut ? "...\"" : "\"";
  return out;
}

// A value as the user wrote it, short enough for a one-line message.
std::string render(const toml::node& n, int depth = 0) {
  if (auto v = n.as_string()) return quote(v->get(), 60);
  if (auto v = n.as_integer()) return std::to_string(v->get());
  if (auto v = n.as_floating_point()) return format_value(v->get());
  if (auto v = n.as_boolean()) return v->get() ? "true" : "false";
  if (auto a = n.as_array()) {
    if (depth > 1) return "[...]";
    std::string out = "[";
    for (std::size_t i = 0; i < a->size(); ++i) {
      if (i == 6) {
        out += ", ...";
        break;
      }
      out += (i ? ", " : "") + render(*a->get(i), depth + 1);
    }
    return out + "]";
  }
  if (n.is_table()) return "{...}";
  std::ostringstream os;
  if (auto v = n.as_date()) os << v->get();
  else if (auto t = n.as_time()) os << t->get();
  else if (auto dt = n.as_date_time()) os << dt->get();
  return os.str();
}

const char* type_name(const toml::node& n) {
  switch (n.type()) {
    case toml::node_type::string: return "a string";
    case toml::node_type::integer: return "an integer";
    case toml::node_type::floating_point: return "a float";
    case toml::node_type::boolean: return "a boolean";
    case toml::node_type::array: return "an array";
    case toml::node_type::table: return "a table";
    default: return "a date or time";
  }
}

std::string locate(const toml::node& n, const std::string& fallback) {
  const auto& r = n.source();
  if (!r.path) return fallback;
  if (r.path->rfind("--set ", 0) == 0) return *r.path;
  return *r.path + ":" + std::to_string(r.begin.line);
}

std::string fmt(double v) { return format_value(v); }

bool valid_name(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  return std::all_of(s.begin(), s.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.';
  });
}

// One table of the document being read: typed access to its keys with located errors.
class Sec {
 public:
  Sec(const toml::table* t, std::string path, std::string loc, std::string schema_path)
      : t_(t), path_(std::move(path)), loc_(std::move(loc)), schema_(std::move(schema_path)) {}

  bool present() const { return t_ != nullptr; }
  const toml::table* table() const { return t_; }
  const toml::node* get(std::string_view k) const { return t_ ? t_->get(k) : nullptr; }
  bool has(std::string_view k) const { return get(k) != nullptr; }
  std::string key(std::string_view k) const {
    return path_.empty() ? std::string(k) : path_ + "." + std::string(k);
  }
  const std::string& loc() const { return loc_; }
  std::string where(const toml::node* n) const { return n ? locate(*n, loc_) : loc_; }

  [[noreturn]] void fail(std::string_view k, const std::string& rule,
                         const std::string& shown = "<missing>") const {
    const toml::node* n = get(k);
    throw InputError(where(n) + ": " + key(k) + " = " + (n ? render(*n) : shown) + ": " + rule);
  }

  // Unknown keys are errors, with the nearest valid key suggested.
  void only(const Keys& allowed, const Keys& other_kind = {}, std::string_view kind = {}) const {
    if (!t_) return;
    for (auto&& [k, v] : *t_) {
      const std::string_view name = k.str();
      if (std::find(allowed.begin(), allowed.end(), name) != allowed.end()) continue;
      std::string rule;
      if (std::find(other_kind.begin(), other_kind.end(), name) != other_kind.end())
        rule = "not a key of kind = \"" + std::string(kind) + "\" legs (valid here: " +
               join(allowed) + ")";
      else
        rule = "unknown key; " + suggestion(name, allowed, other_kind, kind);
      const std::string at = k.source().path ? locate_key(k) : where(&v);
      throw InputError(at + ": " + key(name) + " = " + render(v) + ": " + rule);
    }
  }

  Sec sub(std::string_view k) const {
    const toml::node* n = get(k);
    if (n && !n->is_table()) fail(k, "must be a table ([" + key(k) + "]), not " + type_name(*n));
    return Sec(n ? n->as_table() : nullptr, key(k), n ? where(n) : loc_,
               schema_.empty() ? std::string(k) : schema_ + "." + std::string(k));
  }

  double number(std::string_view k, std::optional<double> def, bool (*ok)(double),
                const std::string& rule) const {
    const toml::node* n = get(k);
    if (!n) {
      if (def) return *def;
      fail(k, "required; must be a number " + rule);
    }
    double v;
    if (auto i = n->as_integer()) v = static_cast<double>(i->get());
    else if (auto f = n->as_floating_point()) v = f->get();
    else fail(k, "must be a number " + rule + ", not " + type_name(*n));
    if (!std::isfinite(v)) fail(k, "must be a finite number " + rule);
    if (!ok(v)) fail(k, "must be " + rule);
    return v;
  }

  std::int64_t integer(std::string_view k, std::optional<std::int64_t> def, std::int64_t lo,
                       std::int64_t hi) const {
    const std::string rule = "an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
    const toml::node* n = get(k);
    if (!n) {
      if (def) return *def;
      fail(k, "required; must be " + rule);
    }
    auto i = n->as_integer();
    if (!i) fail(k, "must be " + rule + ", not " + type_name(*n));
    if (i->get() < lo || i->get() > hi) fail(k, "must be " + rule);
    return i->get();
  }

  bool boolean(std::string_view k, bool def) const {
    const toml::node* n = get(k);
    if (!n) return def;
    auto b = n->as_boolean();
    if (!b) fail(k, std::string("must be true or false, not ") + type_name(*n));
    return b->get();
  }

  std::string string(std::string_view k, std::optional<std::string> def) const {
    const toml::node* n = get(k);
    if (!n) {
      if (def) return *def;
      fail(k, "required; must be a string");
    }
    auto s = n->as_string();
    if (!s) fail(k, std::string("must be a string, not ") + type_name(*n));
    return s->get();
  }

  // One of a fixed set of words; returns its index.
  int choice(std::string_view k, std::optional<int> def, const Keys& words) const {
    std::string rule = "must be one of";
    for (std::size_t i = 0; i < words.size(); ++i)
      rule += std::string(i ? ", " : " ") + "\"" + std::string(words[i]) + "\"";
    const toml::node* n = get(k);
    if (!n) {
      if (def) return *def;
      fail(k, "required; " + rule);
    }
    auto s = n->as_string();
    if (!s) fail(k, rule + ", not " + type_name(*n));
    for (std::size_t i = 0; i < words.size(); ++i)
      if (s->get() == words[i]) return static_cast<int>(i);
    fail(k, rule);
  }

  const toml::array* array(std::string_view k, std::size_t max_size) const {
    const toml::node* n = get(k);
    if (!n) return nullptr;
    auto a = n->as_array();
    if (!a) fail(k, std::string("must be an array, not ") + type_name(*n));
    if (a->size() > max_size)
      fail(k, "must have at most " + std::to_string(max_size) + " elements, not " +
                  std::to_string(a->size()));
    return a;
  }

  // Element i of array k, failing with the element's own location and value.
  [[noreturn]] void fail_element(std::string_view k, std::size_t i, const std::string& rule) const {
    const toml::node& e = *get(k)->as_array()->get(i);
    throw InputError(where(&e) + ": " + key(k) + "." + std::to_string(i) + " = " + render(e) + ": " +
                     rule);
  }

  std::vector<double> numbers(std::string_view k, std::size_t max_size, bool (*ok)(double),
                              const std::string& rule) const {
    const toml::array* a = array(k, max_size);
    std::vector<double> out;
    if (!a) return out;
    for (std::size_t i = 0; i < a->size(); ++i) {
      const toml::node& e = *a->get(i);
      double v;
      if (auto n = e.as_integer()) v = static_cast<double>(n->get());
      else if (auto f = e.as_floating_point()) v = f->get();
      else fail_element(k, i, "must be a number " + rule + ", not " + type_name(e));
      if (!std::isfinite(v) || !ok(v)) fail_element(k, i, "must be a finite number " + rule);
      out.push_back(v);
    }
    return out;
  }

 private:
  std::string locate_key(const toml::key& k) const {
    const auto& r = k.source();
    if (r.path->rfind("--set ", 0) == 0) return *r.path;
    return *r.path + ":" + std::to_string(r.begin.line);
  }

  std::string suggestion(std::string_view name, const Keys& allowed, const Keys& other_kind,
                         std::string_view kind) const {
    const std::size_t close = std::max<std::size_t>(2, name.size() / 3);
    const auto nearest = [&](const Keys& keys) {
      std::pair<std::size_t, std::string_view> best{std::string::npos, {}};
      for (auto a : keys) best = std::min(best, {edit_distance(name, a), a});
      return best;
    };
    if (auto [d, best] = nearest(allowed); d <= close) return "did you mean '" + key(best) + "'?";
    if (auto [d, best] = nearest(other_kind); d <= close)
      return "did you mean '" + key(best) + "'? (not a key of kind = \"" + std::string(kind) +
             "\" legs)";
    // A key that belongs to another table.
    for (const auto& t : schema())
      for (auto a : t.keys)
        if (t.path != schema_ && edit_distance(name, a) <= 1 && !t.path.empty())
          return "did you mean '" + std::string(t.path) + "." + std::string(a) + "'?";
    return "valid keys here: " + join(allowed);
  }

  const toml::table* t_;
  std::string path_, loc_, schema_;
};

bool positive(double v) { return v > 0; }
bool non_negative(double v) { return v >= 0; }

// Overrides: parse "KEY=VALUE" as a one-line TOML document and graft it onto the scene's table.
// Nodes keep their source ("--set KEY=VALUE"), so errors about them point at the override.
void merge_table(toml::table& dst, toml::table& src, const std::string& where,
                 const std::string& path);

void merge_array(toml::array& dst, toml::table& src, const std::string& where,
                 const std::string& path) {
  for (auto&& [k, v] : src) {
    const std::string_view name = k.str();
    const std::string full = path + "." + std::string(name);
    std::size_t idx = 0;
    const bool digits = !name.empty() && name.size() <= 9 &&
                        std::all_of(name.begin(), name.end(), [](char c) { return c >= '0' && c <= '9'; });
    if (digits) std::from_chars(name.data(), name.data() + name.size(), idx);
    if (!digits || idx >= dst.size())
      throw InputError(where + ": " + full + ": " + path + " is an array of " +
                       std::to_string(dst.size()) + " elements; index it with 0.." +
                       std::to_string(dst.size() == 0 ? 0 : dst.size() - 1));
    toml::node& e = *dst.get(idx);
    if (v.is_table() && !v.as_table()->is_inline()) {
      if (auto t = e.as_table()) merge_table(*t, *v.as_table(), where, full);
      else if (auto a = e.as_array()) merge_array(*a, *v.as_table(), where, full);
      else
        throw InputError(where + ": " + full + " = " + render(e) + ": is not a table or array");
    } else {
      dst.replace(dst.cbegin() + static_cast<std::ptrdiff_t>(idx), std::move(v));
    }
  }
}

void merge_table(toml::table& dst, toml::table& src, const std::string& where,
                 const std::string& path) {
  for (auto&& [k, v] : src) {
    const std::string name(k.str());
    const std::string full = path.empty() ? name : path + "." + name;
    toml::node* d = dst.get(name);
    if (d && v.is_table() && !v.as_table()->is_inline()) {
      if (auto t = d->as_table()) {
        merge_table(*t, *v.as_table(), where, full);
        continue;
      }
      if (auto a = d->as_array()) {
        merge_array(*a, *v.as_table(), where, full);
        continue;
      }
      throw InputError(where + ": " + full + " = " + render(*d) + ": is not a table or array");
    }
    dst.insert_or_assign(name, std::move(v));
  }
}

std::string trim(std::string_view s) {
  const auto b = s.find_first_not_of(" \t");
  if (b == std::string_view::npos) return "";
  const auto e = s.find_last_not_of(" \t");
  return std::string(s.substr(b, e - b + 1));
}

// toml++ 3.3 reaches __builtin_unreachable (undefined behaviour) when it asks whether some non-ASCII
// characters (U+00A1..U+0499, U+2D3E..U+3137, U+FBC6..U+FEFE) are whitespace, which it does outside
// strings, inside quoted keys, and after a backslash in multi-line basic strings (found by
// tests/fuzz). TOML allows non-ASCII only in strings and comments, and no scene key is non-ASCII, so
// refusing it in those places first costs nothing valid except a line-ending backslash followed by
// non-ASCII text in a """ string.
void refuse_unsafe_unicode(std::string_view t, const std::string& where, bool with_line) {
  std::size_t line = 1, col = 1;
  std::vector<char> stack;  // open arrays 'A' and inline tables 'T'
  bool key_pos = true, header = false;
  bool in_bare = false;  // inside a value's bare token (number, boolean, date or junk)
  std::size_t i = 0;
  if (t.substr(0, 3) == "\xEF\xBB\xBF") i = 3;  // a byte-order mark is fine
  const auto fail = [&](const char* what) {
    throw InputError(where + (with_line ? ":" + std::to_string(line) + ":" + std::to_string(col) : "") +
                     ": malformed TOML: non-ASCII character " + what);
  };
  const auto step = [&] {
    const unsigned char c = static_cast<unsigned char>(t[i++]);
    if (c == '\n') line += 1, col = 1;
    else if ((c & 0xC0) != 0x80) ++col;
  };
  const auto run_of = [&](char q) {
    std::size_t n = 0;
    while (i + n < t.size() && t[i + n] == q) ++n;
    return n;
  };
  char prev = '\n';  // the last character outside strings and comments
  while (i < t.size()) {
    const char c = t[i];
    if (static_cast<unsigned char>(c) >= 0x80) fail("outside a string or comment");
    if (c == '#') {
      while (i < t.size() && t[i] != '\n') step();
      continue;
    }
    // A quote inside a bare token (1'x', 0.'x', 0x0_V['x', 66='x') does not open a string: toml++ scans a
    // value's bare token raw up to whitespace, ] } , or # (in_bare); in a key a dot separates (a.'b').
    const bool token_start = std::string_view(" \t\r\n=[{,.").find(prev) != std::string_view::npos;
    if ((c == '"' || c == '\'') && token_start && !in_bare) {
      const bool is_key = key_pos, multi = run_of(c) >= 3;
      for (int k = 0; k < (multi ? 3 : 1); ++k) step();
      while (i < t.size()) {
        const char d = t[i];
        if (static_cast<unsigned char>(d) >= 0x80 && is_key) fail("in a quoted key");
        if (!multi && d == '\n') break;  // unterminated: toml++ reports it
        if (d == '\\' && c == '"') {
          step();
          if (multi) {
            bool skipped = false;
            while (i < t.size() && (t[i] == ' ' || t[i] == '\t' || t[i] == '\n' || t[i] == '\r')) step(), skipped = true;
            if (i < t.size() && static_cast<unsigned char>(t[i]) >= 0x80)
              fail(skipped ? "after a line-ending backslash in a \"\"\" string" : "after a backslash");
          }
          if (i < t.size() && static_cast<unsigned char>(t[i]) < 0x80) step();
          continue;
        }
        if (d == c) {
          if (!multi) {
            step();
            break;
          }
          const std::size_t n = run_of(c);
          if (n >= 3) {
            for (std::size_t k = 0; k < std::min<std::size_t>(n, 5); ++k) step();
            break;
          }
        }
        step();
      }
      prev = c;
      continue;
    }
    prev = c;
    if (std::string_view(" \t\r\n]},").find(c) != std::string_view::npos) {  // toml++'s value terminators
      in_bare = false;
    } else if (!key_pos && !header && !in_bare && c != '[' && c != '{') {
      in_bare = true;
    } else if (in_bare) {
      step();  // the rest of a bare token, [ { = included, is raw text to toml++: no structure
      continue;
    }
    switch (c) {
      case '\n':
        if (stack.empty()) key_pos = true, header = false;
        break;
      case '[':
        if (stack.empty() && key_pos) header = true;
        else stack.push_back('A'), key_pos = false;
        break;
      case ']':
        if (header) header = false, key_pos = false;
        else if (!stack.empty() && stack.back() == 'A') stack.pop_back();
        break;
      case '{':
        stack.push_back('T'), key_pos = true;
        break;
      case '}':
        if (!stack.empty() && stack.back() == 'T') stack.pop_back();
        key_pos = false;
        break;
      case ',':
        key_pos = !stack.empty() && stack.back() == 'T';
        break;
      case '=':
        key_pos = false;
        break;
      default:
        break;
    }
    step();
  }
}

void apply_override(toml::table& root, const std::string& ov) {
  const std::string where = "--set " + ov;
  const auto eq = ov.find('=');
  if (eq == std::string::npos || ov.find_first_of("\n\r") != std::string::npos)
    throw InputError(where + ": must be KEY=VALUE on one line, VALUE in TOML syntax "
                     "(e.g. grains.count=1000 or scene.name=\"x\")");
  refuse_unsafe_unicode(ov, where, false);
  toml::table doc;
  try {
    doc = toml::parse(std::string_view(ov), std::string_view(where));
  } catch (const toml::parse_error& e) {
    throw InputError(where + ": " + trim(ov.substr(0, eq)) + " = " + trim(ov.substr(eq + 1)) +
                     ": not a TOML key and value (" + std::string(e.description()) +
                     "; strings need quotes, e.g. scene.name=\"x\")");
  }
  merge_table(root, doc, where, "");
}

std::string stem(const std::string& path) {
  std::string s = path.substr(path.find_last_of('/') == std::string::npos ? 0 : path.find_last_of('/') + 1);
  if (auto dot = s.rfind('.'); dot != std::string::npos && dot > 0) s.resize(dot);
  for (char& c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.')) c = '_';
  if (s.size() > 64) s.resize(64);
  return s.empty() ? "scene" : s;
}

Material read_material(const Sec& m, const Material& def) {
  m.only(kMaterialKeys);
  Material out;
  out.young = m.number("young", def.young, positive, "> 0 (Pa)");
  out.poisson = m.number("poisson", def.poisson, [](double v) { return v > -1 && v < 0.5; },
                         "in (-1, 0.5)");
  out.restitution = m.number("restitution", def.restitution,
                             [](double v) { return v > 0 && v <= 1; }, "in (0, 1]");
  out.friction = m.number("friction", def.friction, non_negative, ">= 0");
  out.density = m.number("density", def.density, positive, "> 0 (kg/m^3)");
  validate_material(out, m.key(""));  // same rules; a backstop should they ever diverge
  return out;
}

Settle read_settle(const Sec& t, const Settle& def, double min_time, const char* min_rule) {
  t.only(kSettleKeys);
  Settle c;
  c.kind = static_cast<SettleKind>(t.choice("kind", static_cast<int>(def.kind), {"per_grain", "total"}));
  c.threshold = t.number("threshold", def.threshold, positive, "> 0 (J, or m g d of the mean grain)");
  c.unit = static_cast<EnergyUnit>(t.choice("unit", static_cast<int>(def.unit), {"mgd", "J"}));
  c.max_time = t.number("max_time", def.max_time, positive, "> 0 (s)");
  if (c.max_time <= min_time) t.fail("max_time", std::string("must be > ") + min_rule, fmt(c.max_time));
  c.check_interval = t.number("check_interval", def.check_interval, positive, "> 0 (s)");
  if (c.check_interval > c.max_time)
    t.fail("check_interval", "must be <= max_time = " + fmt(c.max_time) + " s", fmt(c.check_interval));
  c.consecutive = static_cast<int>(t.integer("consecutive", def.consecutive, 1, 1000));
  return c;
}

// An intensity given as amplitude_X (m) or gamma_X, exactly one of them.
Intensity read_intensity(const Sec& t, const std::string& a_key, const std::string& g_key,
                         const Scene& s, bool required) {
  const bool has_a = t.has(a_key), has_g = t.has(g_key);
  if (has_a && has_g) t.fail(g_key, "give either " + t.key(a_key) + " or " + t.key(g_key) + ", not both");
  if (!has_a && !has_g) {
    if (required) t.fail(a_key, "required (or " + g_key + "); must be a number > 0 (m)");
    return {};
  }
  Intensity in;
  in.is_gamma = has_g;
  const std::string& k = has_g ? g_key : a_key;
  in.value = t.number(k, std::nullopt, positive, has_g ? "> 0 (A omega^2 / g)" : "> 0 (m)");
  const double a = in.amplitude(s.omega, s.gravity);
  if (!(a <= s.container_height))
    t.fail(k, "gives A = " + fmt(a) + " m: must be <= container.height = " + fmt(s.container_height) +
                  " m (larger amplitudes are surely a typo)");
  return in;
}

Leg read_leg(const Sec& t, int index, const Scene& s) {
  Leg leg;
  leg.kind = static_cast<LegKind>(t.choice("kind", std::nullopt, {"fixed", "continuous", "stepwise"}));
  const Keys& own = leg.kind == LegKind::fixed        ? kLegFixed
                    : leg.kind == LegKind::continuous ? kLegContinuous
                                                      : kLegStepwise;
  Keys allowed = kLegCommon, others;
  allowed.insert(allowed.end(), own.begin(), own.end());
  for (const Keys* part : {&kLegFixed, &kLegContinuous, &kLegStepwise})
    for (auto k : *part)
      if (std::find(allowed.begin(), allowed.end(), k) == allowed.end()) others.push_back(k);
  t.only(allowed, others, to_string(leg.kind));

  leg.name = t.string("name", "leg" + std::to_string(index));
  if (!valid_name(leg.name)) t.fail("name", "must be 1-64 characters of A-Z a-z 0-9 _ . -");
  const int pile = t.choice("pile", index == 0 ? 0 : 1, {"fresh", "continue"});
  if (index == 0 && pile == 1)
    t.fail("pile", "must be \"fresh\" for the first leg (there is no previous pile)");
  leg.fresh = pile == 0;

  const double max_taps = static_cast<double>(kMaxScheduleTaps);
  if (leg.kind == LegKind::fixed) {
    leg.taps = static_cast<int>(t.integer("taps", std::nullopt, 1, kMaxScheduleTaps));
    leg.amplitude = read_intensity(t, "amplitude", "gamma", s, true);
    leg.discard = static_cast<int>(t.integer("discard", 0, 0, leg.taps));
    return leg;
  }
  leg.start = read_intensity(t, "amplitude_start", "gamma_start", s, true);
  leg.end = read_intensity(t, "amplitude_end", "gamma_end", s, true);
  leg.delta = read_intensity(t, "delta_amplitude", "delta_gamma", s, true);
  const double a0 = leg.start.amplitude(s.omega, s.gravity);
  const double a1 = leg.end.amplitude(s.omega, s.gravity);
  const double d1 = leg.delta.amplitude(s.omega, s.gravity);
  const std::string& delta_key = leg.delta.is_gamma ? "delta_gamma" : "delta_amplitude";
  const std::string& end_key = leg.end.is_gamma ? "gamma_end" : "amplitude_end";
  if (leg.kind == LegKind::stepwise) {
    leg.taps_per_step = static_cast<int>(t.integer("taps_per_step", std::nullopt, 1, kMaxScheduleTaps));
    leg.discard = static_cast<int>(t.integer("discard", 0, 0, leg.taps_per_step - 1));
    leg.reverse = t.boolean("reverse", false);
    if (a1 > a0)
      t.fail(end_key, "must not exceed the start A = " + fmt(a0) +
                          " m: stepwise legs decrease (set reverse = true for the increasing branch)");
    if (t.has("delta_steps")) {
      leg.delta_steps = static_cast<int>(t.integer("delta_steps", std::nullopt, 0, kMaxScheduleTaps));
      leg.delta_2 = read_intensity(t, "delta_amplitude_2", "delta_gamma_2", s, true);
    } else if (t.has("delta_amplitude_2") || t.has("delta_gamma_2")) {
      t.fail(t.has("delta_amplitude_2") ? "delta_amplitude_2" : "delta_gamma_2",
             "needs delta_steps (how many decrements use " + delta_key + " first)");
    }
  }
  if (a0 != a1 && d1 > std::fabs(a0 - a1) * (1 + kStepTolerance))
    t.fail(delta_key, "gives dA = " + fmt(d1) + " m: must be <= |end - start| = " +
                          fmt(std::fabs(a0 - a1)) + " m so the steps reach the end");
  const double taps = leg_tap_count(s, leg);
  if (!(taps <= max_taps))
    t.fail(delta_key, "gives " + fmt(taps) + " taps: the leg must have at most " +
                          std::to_string(kMaxScheduleTaps));
  const double last = step_amplitude(s, leg, static_cast<std::int64_t>(leg_step_count(s, leg)) - 1);
  if (!(last > 0))
    t.fail(end_key, "lets the last step reach A = " + fmt(last) + " m: amplitudes must stay > 0");
  return leg;
}

Scene read_scene(const toml::table& root, const std::string& source_name) {
  Scene s;
  const Sec top(&root, "", source_name, "");
  top.only(keys_of(""));

  const Sec sc = top.sub("scene");
  sc.only(keys_of("scene"));
  s.name = sc.string("name", stem(source_name));
  if (!valid_name(s.name)) sc.fail("name", "must be 1-64 characters of A-Z a-z 0-9 _ . -");
  s.description = sc.string("description", "");
  s.gravity = sc.number("gravity", 9.81, positive, "> 0 (m/s^2, along -z)");

  const Sec pv = top.sub("provenance");
  pv.only(keys_of("provenance"));
  s.source = pv.string("source", source_name);
  if (const toml::array* a = pv.array("overrides", 10000))
    for (std::size_t i = 0; i < a->size(); ++i) {
      auto str = a->get(i)->as_string();
      if (!str) pv.fail_element("overrides", i, "must be a string (a --set KEY=VALUE)");
      s.overrides.push_back(str->get());
    }

  const Sec run = top.sub("run");
  run.only(keys_of("run"));
  s.realizations = static_cast<int>(run.integer("realizations", 1, 1, 1'000'000));
  s.seed = static_cast<std::uint64_t>(
      run.integer("seed", 1, 0, std::numeric_limits<std::int64_t>::max()));

  const Sec gr = top.sub("grains");
  gr.only(keys_of("grains"));
  s.count = gr.integer("count", std::nullopt, 1, 10'000'000);
  if (!gr.has("diameters")) gr.fail("diameters", "required; must be an array of numbers > 0 (m)");
  s.diameters = gr.numbers("diameters", 64, positive, "> 0 (m)");
  if (s.diameters.empty()) gr.fail("diameters", "must list at least one diameter (m)");
  for (std::size_t i = 1; i < s.diameters.size(); ++i)
    for (std::size_t j = 0; j < i; ++j)
      if (s.diameters[i] == s.diameters[j])
        gr.fail_element("diameters", i, "must differ from grains.diameters." + std::to_string(j) +
                                            " (give one fraction per distinct size)");
  if (gr.has("fractions")) {
    s.fractions = gr.numbers("fractions", 64, [](double v) { return v > 0 && v <= 1; }, "in (0, 1]");
    if (s.fractions.size() != s.diameters.size())
      gr.fail("fractions", "must have one number fraction per diameter (" +
                               std::to_string(s.diameters.size()) + ")");
    double sum = 0;
    for (double f : s.fractions) sum += f;
    if (std::fabs(sum - 1) > 1e-6) gr.fail("fractions", "must sum to 1 (they sum to " + fmt(sum) + ")");
  } else {
    s.fractions.assign(s.diameters.size(), 1.0 / static_cast<double>(s.diameters.size()));
  }
  s.grain = read_material(gr.sub("material"), Material{});

  const Sec co = top.sub("container");
  co.only(keys_of("container"));
  s.container_diameter = co.number("diameter", std::nullopt, positive, "> 0 (m)");
  s.container_height = co.number("height", std::nullopt, positive, "> 0 (m)");
  s.lid = co.boolean("lid", false);
  s.wall = read_material(co.sub("wall"), s.grain);
  for (std::size_t i = 0; i < s.diameters.size(); ++i)
    if (!(s.diameters[i] < s.container_diameter))
      gr.fail_element("diameters", i, "must be < container.diameter = " + fmt(s.container_diameter) +
                                          " m so the grain fits the container");
  const double h = expected_pile_height(s);
  if (!(h < s.container_height))
    gr.fail("count", "gives a pile " + fmt(h) + " m high at phi = 0.6: must be < container.height = " +
                         fmt(s.container_height) + " m");

  const Sec tap = top.sub("tap");
  tap.only(keys_of("tap"));
  if (tap.has("omega") && tap.has("period")) tap.fail("period", "give either tap.omega or tap.period, not both");
  if (tap.has("period")) {
    s.period = tap.number("period", std::nullopt, positive, "> 0 (s)");
    s.omega = 2 * kPi / s.period;
  } else {
    s.omega = tap.number("omega", std::nullopt, positive, "> 0 (rad/s), or give tap.period (s)");
  }
  const double half = kPi / s.omega;
  const std::string half_rule = "the tap's half period pi/omega = " + fmt(half) + " s";
  s.settle = read_settle(top.sub("settle"), Settle{}, half, half_rule.c_str());

  const Sec po = top.sub("pour");
  po.only(keys_of("pour"));
  const double dmax = max_diameter(s);
  s.pour_z_min = po.number("z_min", dmax, non_negative, ">= 0 (m above the floor)");
  if (s.pour_z_min < dmax / 2)
    po.fail("z_min", "must be >= half the largest diameter, " + fmt(dmax / 2) + " m, so grains start above the floor",
            fmt(s.pour_z_min));
  s.pour_packing = po.number("packing", 0.3, [](double v) { return v > 0 && v <= 0.5; }, "in (0, 0.5]");
  if (!(pour_z_top(s) <= s.container_height))
    po.fail("packing", "puts the insertion region's top at " + fmt(pour_z_top(s)) +
                           " m: must be <= container.height = " + fmt(s.container_height) + " m",
            fmt(s.pour_packing));
  s.pour_settle = read_settle(po.sub("settle"), Scene{}.pour_settle, 0, "0 s");

  const Sec pr = top.sub("protocol");
  pr.only(keys_of("protocol"));
  if (const toml::array* legs = pr.array("leg", 1000)) {
    for (std::size_t i = 0; i < legs->size(); ++i) {
      const toml::node& e = *legs->get(i);
      if (!e.is_table()) pr.fail_element("leg", i, std::string("must be a table ([[protocol.leg]]), not ") + type_name(e));
      const Sec lt(e.as_table(), pr.key("leg") + "." + std::to_string(i), pr.where(&e), "protocol.leg.N");
      s.protocol.push_back(read_leg(lt, static_cast<int>(i), s));
      for (std::size_t j = 0; j < i; ++j)
        if (s.protocol[j].name == s.protocol[i].name)
          lt.fail("name", "must differ from the name of protocol.leg." + std::to_string(j));
    }
  }
  const double taps = total_taps(s);
  if (!(taps <= static_cast<double>(kMaxScheduleTaps)))
    top.fail("protocol", "schedules " + fmt(taps) + " taps: must be at most " + std::to_string(kMaxScheduleTaps));

  const Sec out = top.sub("output");
  out.only(keys_of("output"));
  const std::int64_t big = std::numeric_limits<int>::max();
  s.frames_every = static_cast<int>(out.integer("frames_every", 0, 0, big));
  s.frames_last = out.boolean("frames_last", true);
  s.trace_every = static_cast<int>(out.integer("trace_every", 0, 0, big));
  if (const toml::array* a = out.array("trace_taps", 100000))
    for (std::size_t i = 0; i < a->size(); ++i) {
      auto v = a->get(i)->as_integer();
      if (!v) out.fail_element("trace_taps", i, "must be an integer tap index (0-based, in schedule order)");
      if (v->get() < 0 || static_cast<double>(v->get()) >= taps)
        out.fail_element("trace_taps", i, "must be a tap index in [0, " + fmt(taps - 1) + "] (0-based, the schedule has " + fmt(taps) + " taps)");
      s.trace_taps.push_back(v->get());
    }
  s.trace_interval = out.number("trace_interval", 1e-4, positive, "> 0 (s)");
  s.checkpoint_every = static_cast<int>(out.integer("checkpoint_every", 1, 0, big));

  const Sec an = top.sub("analysis");
  an.only(keys_of("analysis"));
  s.layers = static_cast<int>(an.integer("layers", 0, 0, 10000));
  s.layer_z_min = an.number("z_min", 0.0, non_negative, ">= 0 (m above the floor)");
  s.layer_z_max = an.number("z_max", s.layers > 0 ? std::nullopt : std::optional<double>(0.0),
                            non_negative, ">= 0 (m above the floor)");
  s.wall_band = an.number("wall_band", 0.0, non_negative, ">= 0 (m)");
  if (s.layers > 0) {
    if (!(s.layer_z_max > s.layer_z_min))
      an.fail("z_max", "must be > analysis.z_min = " + fmt(s.layer_z_min) + " m", fmt(s.layer_z_max));
    if (s.layer_z_max > s.container_height)
      an.fail("z_max", "must be <= container.height = " + fmt(s.container_height) + " m (layers inside the container)");
    if (!(s.wall_band < s.container_diameter / 2))
      an.fail("wall_band", "must be < the container radius " + fmt(s.container_diameter / 2) + " m", fmt(s.wall_band));
  }

  const Sec en = top.sub("engine");
  en.only(keys_of("engine"));
  s.dt = en.number("dt", 0.0, non_negative, ">= 0 (s; 0: automatic)");
  s.dt_override = en.boolean("dt_override", false);
  s.skin = en.number("skin", 0.0, non_negative, ">= 0 (m; 0: a twentieth of the largest diameter)");
  if (s.skin > dmax)
    en.fail("skin", "must be <= the largest diameter " + fmt(dmax) + " m (larger skins only inflate the neighbor lists)");
  s.liggghts_tangential = en.boolean("liggghts_tangential", false);
  s.energy_ledger = en.boolean("energy_ledger", false);
  s.reorder_every = static_cast<int>(en.integer("reorder_every", 10, 0, big));
  s.balance_threads = en.boolean("balance_threads", true);
  s.guard_every = static_cast<int>(en.integer("guard_every", 200, 0, big));
  s.guard_max_overlap = en.number("guard_max_overlap", 0.25, [](double v) { return v > 0 && v <= 1; },
                                  "in (0, 1] (overlap / radius)");
  s.guard_speed_factor = en.number("guard_speed_factor", 10.0, [](double v) { return v >= 1; },
                                   ">= 1 (x v_max)");
  s.use_device = en.boolean("use_device", true);
  if (s.dt > 0) {
    const TimeStep ts = derive_time_step(min_diameter(s) / 2, dmax / 2, s.grain, s.wall,
                                         impact_speed_bound(s));
    try {
      check_user_time_step(s.dt, ts, s.dt_override, "engine.dt");
    } catch (const InputError& e) {
      throw InputError(en.where(en.get("dt")) + ": " + e.what());
    }
  }
  return s;
}

// ---- writing ------------------------------------------------------------------------------

std::string num(double v) {
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof buf, v);
  std::string s(buf, r.ptr);
  // TOML tells floats from integers by the point or the exponent.
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
  // 1e+08 -> 1e8, 5e-04 -> 5e-4: the same digits, as people write them.
  if (const auto e = s.find('e'); e != std::string::npos) {
    std::string mant = s.substr(0, e), exp = s.substr(e + 1);
    const bool neg = !exp.empty() && exp[0] == '-';
    if (!exp.empty() && (exp[0] == '+' || exp[0] == '-')) exp.erase(0, 1);
    exp.erase(0, std::min(exp.find_first_not_of('0'), exp.size() - 1));
    s = mant + "e" + (neg ? "-" : "") + exp;
  }
  return s;
}

class Writer {
 public:
  void header(const std::string& h, const std::string& comment = "") {
    if (!out_.empty()) out_ += "\n";
    out_ += h;
    if (!comment.empty()) out_ += "  # " + comment;
    out_ += "\n";
  }
  void raw(const std::string& key, const std::string& value, const std::string& comment) {
    out_ += key + " = " + value;
    if (!comment.empty()) out_ += "  # " + comment;
    out_ += "\n";
  }
  void real(const std::string& k, double v, const std::string& c = "") { raw(k, num(v), c); }
  void integer(const std::string& k, std::int64_t v, const std::string& c = "") {
    raw(k, std::to_string(v), c);
  }
  void boolean(const std::string& k, bool v, const std::string& c = "") {
    raw(k, v ? "true" : "false", c);
  }
  void string(const std::string& k, const std::string& v, const std::string& c = "") {
    raw(k, quote(v), c);
  }
  void reals(const std::string& k, const std::vector<double>& v, const std::string& c = "") {
    std::string s = "[";
    for (std::size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + num(v[i]);
    raw(k, s + "]", c);
  }
  void intensity(const std::string& a_key, const std::string& g_key, const Intensity& in) {
    if (in.is_gamma) real(g_key, in.value, "A omega^2 / g");
    else real(a_key, in.value, "m");
  }
  void material(const Material& m) {
    real("young", m.young, "Pa");
    real("poisson", m.poisson);
    real("restitution", m.restitution);
    real("friction", m.friction);
    real("density", m.density, "kg/m^3");
  }
  void settle(const Settle& c) {
    string("kind", c.kind == SettleKind::per_grain ? "per_grain" : "total");
    real("threshold", c.threshold, c.unit == EnergyUnit::mgd ? "m g d of the mean grain" : "J");
    string("unit", c.unit == EnergyUnit::mgd ? "mgd" : "J");
    real("max_time", c.max_time, "s");
    real("check_interval", c.check_interval, "s");
    integer("consecutive", c.consecutive);
  }
  std::string str() const { return out_; }

 private:
  std::string out_;
};

}  // namespace

void check_toml_text(std::string_view text, const std::string& where) {
  refuse_unsafe_unicode(text, where, true);
}

const char* to_string(LegKind k) {
  switch (k) {
    case LegKind::fixed: return "fixed";
    case LegKind::continuous: return "continuous";
    case LegKind::stepwise: return "stepwise";
  }
  return "?";
}

Scene parse_scene(std::string_view text, const std::string& source_name,
                  const std::vector<std::string>& overrides) {
  refuse_unsafe_unicode(text, source_name, true);
  toml::table root;
  try {
    root = toml::parse(text, std::string_view(source_name));
  } catch (const toml::parse_error& e) {
    const auto& b = e.source().begin;
    throw InputError(source_name + ":" + std::to_string(b.line) + ":" + std::to_string(b.column) +
                     ": malformed TOML: " + std::string(e.description()));
  }
  for (const std::string& ov : overrides) apply_override(root, ov);
  Scene s;
  try {
    s = read_scene(root, source_name);
  } catch (const InputError& e) {
    // A rule between two keys can fail at a file line because of an override of the other key.
    const std::string msg = e.what();
    if (overrides.empty() || msg.rfind("--set ", 0) == 0) throw;
    std::string with;
    for (const std::string& ov : overrides) with += (with.empty() ? "" : ", ") + ("--set " + ov);
    throw InputError(msg + " (with " + with + ")");
  }
  s.overrides.insert(s.overrides.end(), overrides.begin(), overrides.end());
  return s;
}

Scene load_scene(const std::string& path, const std::vector<std::string>& overrides) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    throw InputError(path + ": cannot read the scene file (no such regular file)");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path + ": cannot read the scene file");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_scene(text.str(), path, overrides);
}

std::string effective_scene_toml(const Scene& s) {
  Writer w;
  w.header("# Effective scene: every key explicit (docs/scenes.md). Reads back to the same scene.");
  w.header("[scene]");
  w.string("name", s.name);
  w.string("description", s.description);
  w.real("gravity", s.gravity, "m/s^2, along -z");

  w.header("[provenance]", "where this scene came from");
  w.string("source", s.source);
  std::string ov = "[";
  for (std::size_t i = 0; i < s.overrides.size(); ++i) ov += (i ? ", " : "") + quote(s.overrides[i]);
  w.raw("overrides", ov + "]", "--set KEY=VALUE, in order");

  w.header("[run]");
  w.integer("realizations", s.realizations);
  w.integer("seed", static_cast<std::int64_t>(s.seed));

  w.header("[container]");
  w.real("diameter", s.container_diameter, "m");
  w.real("height", s.container_height, "m");
  w.boolean("lid", s.lid);
  w.header("[container.wall]");
  w.material(s.wall);

  w.header("[grains]");
  w.integer("count", s.count);
  w.reals("diameters", s.diameters, "m");
  w.reals("fractions", s.fractions, "by number");
  w.header("[grains.material]");
  w.material(s.grain);

  w.header("[tap]", "half sine z = A sin(omega t), 0 <= t <= pi/omega");
  if (s.period > 0) w.real("period", s.period, "s; omega = 2 pi / period = " + num(s.omega) + " rad/s");
  else w.real("omega", s.omega, "rad/s");

  w.header("[settle]", "when a tapped pile counts as static");
  w.settle(s.settle);

  w.header("[pour]");
  w.real("z_min", s.pour_z_min, "m above the floor");
  w.real("packing", s.pour_packing, "volume fraction of the insertion region");
  w.header("[pour.settle]");
  w.settle(s.pour_settle);

  w.header("[protocol]");
  for (const Leg& leg : s.protocol) {
    w.header("[[protocol.leg]]");
    w.string("kind", to_string(leg.kind));
    w.string("name", leg.name);
    w.string("pile", leg.fresh ? "fresh" : "continue");
    if (leg.kind == LegKind::fixed) {
      w.integer("taps", leg.taps);
      w.intensity("amplitude", "gamma", leg.amplitude);
      w.integer("discard", leg.discard);
      continue;
    }
    w.intensity("amplitude_start", "gamma_start", leg.start);
    w.intensity("amplitude_end", "gamma_end", leg.end);
    w.intensity("delta_amplitude", "delta_gamma", leg.delta);
    if (leg.kind == LegKind::stepwise) {
      w.integer("taps_per_step", leg.taps_per_step);
      w.integer("discard", leg.discard);
      if (leg.delta_steps >= 0) {
        w.integer("delta_steps", leg.delta_steps);
        w.intensity("delta_amplitude_2", "delta_gamma_2", leg.delta_2);
      }
      w.boolean("reverse", leg.reverse);
    }
  }

  w.header("[output]");
  w.integer("frames_every", s.frames_every, "taps; 0: none");
  w.boolean("frames_last", s.frames_last);
  w.integer("trace_every", s.trace_every, "taps; 0: none");
  std::string tt = "[";
  for (std::size_t i = 0; i < s.trace_taps.size(); ++i) tt += (i ? ", " : "") + std::to_string(s.trace_taps[i]);
  w.raw("trace_taps", tt + "]", "schedule indices, 0-based");
  w.real("trace_interval", s.trace_interval, "s");
  w.integer("checkpoint_every", s.checkpoint_every, "taps; 0: none");

  w.header("[analysis]");
  w.integer("layers", s.layers);
  w.real("z_min", s.layer_z_min, "m");
  w.real("z_max", s.layer_z_max, "m");
  w.real("wall_band", s.wall_band, "m");

  w.header("[engine]");
  w.real("dt", s.dt, "s; 0: automatic");
  w.boolean("dt_override", s.dt_override);
  w.real("skin", s.skin, "m; 0: a twentieth of the largest diameter");
  w.boolean("liggghts_tangential", s.liggghts_tangential);
  w.boolean("energy_ledger", s.energy_ledger);
  w.integer("reorder_every", s.reorder_every);
  w.boolean("balance_threads", s.balance_threads);
  w.integer("guard_every", s.guard_every);
  w.real("guard_max_overlap", s.guard_max_overlap);
  w.real("guard_speed_factor", s.guard_speed_factor);
  w.boolean("use_device", s.use_device);
  return w.str();
}

double mean_diameter(const Scene& s) {
  double d = 0;
  for (std::size_t i = 0; i < s.diameters.size(); ++i) d += s.fractions[i] * s.diameters[i];
  return d;
}

double mean_grain_mass(const Scene& s) {
  double m = 0;
  for (std::size_t i = 0; i < s.diameters.size(); ++i)
    m += s.fractions[i] * sphere_mass(s.diameters[i] / 2, s.grain.density);
  return m;
}

double mean_grain_volume(const Scene& s) {
  double v = 0;
  for (std::size_t i = 0; i < s.diameters.size(); ++i) {
    const double r = s.diameters[i] / 2;
    v += s.fractions[i] * 4.0 / 3.0 * kPi * r * r * r;
  }
  return v;
}

double mgd(const Scene& s) { return mean_grain_mass(s) * s.gravity * mean_diameter(s); }

double max_diameter(const Scene& s) {
  return s.diameters.empty() ? 0 : *std::max_element(s.diameters.begin(), s.diameters.end());
}

double min_diameter(const Scene& s) {
  return s.diameters.empty() ? 0 : *std::min_element(s.diameters.begin(), s.diameters.end());
}

double expected_pile_height(const Scene& s, double phi) {
  const double r = s.container_diameter / 2;
  return static_cast<double>(s.count) * mean_grain_volume(s) / (phi * kPi * r * r);
}

double pour_radius(const Scene& s) { return (s.container_diameter - max_diameter(s)) / 2; }

double pour_z_top(const Scene& s) {
  const double r = pour_radius(s);
  return s.pour_z_min + static_cast<double>(s.count) * mean_grain_volume(s) / (s.pour_packing * kPi * r * r);
}

double max_amplitude(const Scene& s) {
  double a = 0;
  for (std::size_t i = 0; i < s.protocol.size(); ++i)
    a = std::max(a, summarize_leg(s, static_cast<int>(i)).a_max);
  return a;
}

double impact_speed_bound(const Scene& s) {
  // A grain dropped from the insertion top, or met by the floor rising at A omega while it falls
  // at up to A omega: the tap's relative speed is at most 2 A omega.
  return std::max({std::sqrt(2 * s.gravity * pour_z_top(s)), 2 * max_amplitude(s) * s.omega, 0.1});
}

double tap_speed_bound(const Scene& s) {
  return std::max(2 * max_amplitude(s) * s.omega, 0.1);
}

double settle_threshold_total(const Scene& s, const Settle& c) {
  const double joules = c.unit == EnergyUnit::mgd ? c.threshold * mgd(s) : c.threshold;
  return c.kind == SettleKind::per_grain ? joules * static_cast<double>(s.count) : joules;
}

std::vector<std::string> scene_warnings(const Scene& s) {
  std::vector<std::string> w;
  const double h = expected_pile_height(s);
  if (s.layers > 0 && s.layer_z_max > h)
    w.push_back("analysis.z_max = " + fmt(s.layer_z_max) + " m lies above the expected pile height " +
                fmt(h) + " m (phi = 0.6): the top layers will be partly empty");
  const double pile = static_cast<double>(s.count) * mgd(s);
  for (const auto& [name, c] : {std::pair<const char*, const Settle*>{"settle", &s.settle},
                                {"pour.settle", &s.pour_settle}})
    if (settle_threshold_total(s, *c) >= pile)
      w.push_back(std::string(name) + ".threshold allows a total kinetic energy of " +
                  fmt(settle_threshold_total(s, *c)) + " J, at least the pile's whole N m g d = " +
                  fmt(pile) + " J: every state would count as settled");
  if (!s.frames_last && s.frames_every == 0) w.push_back("output keeps no settled frames");
  if (s.dt_override) w.push_back("engine.dt_override is set: the time-step bound is not enforced");
  return w;
}

EngineConfig engine_config(const Scene& s) {
  EngineConfig c;
  c.grain = s.grain;
  c.wall = s.wall;
  c.liggghts_tangential = s.liggghts_tangential;
  c.gravity = s.gravity;
  c.container_radius = s.container_diameter / 2;
  c.side_wall = true;
  c.lid = s.lid;
  c.lid_height = s.container_height;
  c.moving_walls = total_taps(s) > 0;
  c.dt = s.dt;
  c.dt_override = s.dt_override;
  c.v_max = impact_speed_bound(s);
  c.skin = s.skin;
  c.reorder_every = s.reorder_every;
  c.guard_every = s.guard_every;
  c.guard_max_overlap = s.guard_max_overlap;
  c.guard_speed_factor = s.guard_speed_factor;
  // Only when asked: the energy traces and E_eff come from the layers' energies
  // (System::label_energies), nothing the CLI writes reads the per-grain work, and it costs 5 % of
  // every step.
  c.tally = s.energy_ledger;
  c.balance_threads = s.balance_threads;
  c.use_device = s.use_device;
  return c;
}

std::vector<double> draw_diameters(const Scene& s, std::uint64_t seed) {
  const std::size_t k = s.diameters.size();
  const auto n = static_cast<std::uint64_t>(s.count);
  std::vector<std::uint64_t> counts(k);
  std::vector<std::pair<double, std::size_t>> rest(k);
  std::uint64_t given = 0;
  for (std::size_t i = 0; i < k; ++i) {
    const double exact = s.fractions[i] * static_cast<double>(n);
    counts[i] = static_cast<std::uint64_t>(std::floor(exact));
    given += counts[i];
    rest[i] = {exact - std::floor(exact), i};
  }
  // Largest remainders first; ties go to the earlier diameter.
  std::stable_sort(rest.begin(), rest.end(), [](auto& a, auto& b) { return a.first > b.first; });
  for (std::size_t j = 0; given < n; j = (j + 1) % k, ++given) ++counts[rest[j].second];
  for (std::size_t j = 0; given > n; j = (j + 1) % k)
    if (counts[rest[k - 1 - j].second] > 0) --counts[rest[k - 1 - j].second], --given;
  std::vector<double> d;
  d.reserve(n);
  for (std::size_t i = 0; i < k; ++i) d.insert(d.end(), counts[i], s.diameters[i]);
  // splitmix64 and Lemire's bounded draw: std::shuffle's order differs between libraries.
  std::uint64_t state = seed;
  const auto next = [&state] {
    std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  };
  for (std::uint64_t i = d.size(); i > 1; --i) {
    unsigned __int128 m = static_cast<unsigned __int128>(next()) * i;
    auto low = static_cast<std::uint64_t>(m);
    if (low < i) {
      const std::uint64_t t = (0 - i) % i;
      while (low < t) {
        m = static_cast<unsigned __int128>(next()) * i;
        low = static_cast<std::uint64_t>(m);
      }
    }
    std::swap(d[i - 1], d[static_cast<std::size_t>(m >> 64)]);
  }
  return d;
}

}  // namespace tapdem
