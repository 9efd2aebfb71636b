// The two error kinds every entry point maps to exit codes: bad input (2) and runtime failure (3).
#pragma once

#include <stdexcept>
#include <string>

namespace tapdem {

inline constexpr int kExitOk = 0, kExitBadInput = 2, kExitRuntime = 3, kExitIo = 4;

// Bad input: the message names the key, the value and the rule.
struct InputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// The simulation left physical bounds (non-finite state, excessive overlap, energy growth).
struct RuntimeFailure : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// A file could not be written or read.
struct IoError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

std::string format_value(double v);

}  // namespace tapdem
