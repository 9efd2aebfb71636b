// Just enough JSON for the tests that read tapdem's --json output back: objects, arrays, numbers,
// strings (with backslash escapes kept literal), booleans and null.
#pragma once

#include <cctype>
#include <cmath>
#include <cstddef>
#include <cstdlib>
#include <map>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

namespace tapdem::testing {

struct Json {
  std::variant<std::nullptr_t, bool, double, std::string, std::vector<Json>, std::map<std::string, Json>> v;
  bool has(const std::string& k) const {
    const auto* m = std::get_if<std::map<std::string, Json>>(&v);
    return m && m->count(k);
  }
  // Throws std::out_of_range naming nothing; tests wrap reads in SCOPED_TRACE where it helps.
  const Json& operator[](const std::string& k) const { return std::get<std::map<std::string, Json>>(v).at(k); }
  const std::vector<Json>& array() const { return std::get<std::vector<Json>>(v); }
  bool is_number() const { return std::holds_alternative<double>(v); }
  // null reads as NaN: tapdem writes non-finite figures as null.
  double number() const { return std::holds_alternative<std::nullptr_t>(v) ? NAN : std::get<double>(v); }
  bool boolean() const { return std::get<bool>(v); }
  const std::string& str() const { return std::get<std::string>(v); }
};

class JsonParser {
 public:
  explicit JsonParser(const std::string& s) : s_(s) {}
  Json document() {
    Json j = value();
    skip();
    if (i_ != s_.size()) fail("trailing text after the JSON value");
    return j;
  }

 private:
  [[noreturn]] void fail(const std::string& why) const {
    throw std::runtime_error("JSON: " + why + " at offset " + std::to_string(i_));
  }
  void skip() {
    while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_;
  }
  void expect(char c) {
    skip();
    if (i_ >= s_.size() || s_[i_] != c) fail(std::string("expected ") + c);
    ++i_;
  }
  bool peek(char c) {
    skip();
    return i_ < s_.size() && s_[i_] == c;
  }
  std::string string() {
    expect('"');
    std::string out;
    while (i_ < s_.size() && s_[i_] != '"') {
      if (s_[i_] == '\\' && i_ + 1 < s_.size()) ++i_;
      out += s_[i_++];
    }
    if (i_ >= s_.size()) fail("unterminated string");
    ++i_;
    return out;
  }
  Json value() {
    skip();
    if (i_ >= s_.size()) fail("unexpected end");
    const char c = s_[i_];
    if (c == '{') {
      ++i_;
      std::map<std::string, Json> m;
      if (peek('}')) return ++i_, Json{m};
      for (;;) {
        std::string k = string();
        expect(':');
        m[k] = value();
        if (peek('}')) return ++i_, Json{m};
        expect(',');
      }
    }
    if (c == '[') {
      ++i_;
      std::vector<Json> a;
      if (peek(']')) return ++i_, Json{a};
      for (;;) {
        a.push_back(value());
        if (peek(']')) return ++i_, Json{a};
        expect(',');
      }
    }
    if (c == '"') return Json{string()};
    if (s_.compare(i_, 4, "null") == 0) return i_ += 4, Json{nullptr};
    if (s_.compare(i_, 4, "true") == 0) return i_ += 4, Json{true};
    if (s_.compare(i_, 5, "false") == 0) return i_ += 5, Json{false};
    const char* begin = s_.c_str() + i_;
    char* end = nullptr;
    const double d = std::strtod(begin, &end);
    if (end == begin) fail("expected a value");
    i_ += static_cast<std::size_t>(end - begin);
    return Json{d};
  }
  const std::string& s_;
  std::size_t i_ = 0;
};

}  // namespace tapdem::testing
