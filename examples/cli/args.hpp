#pragma once
// A small command-line parser for the lpuppet tool: `--name value` options,
// `--flag` switches and positional arguments; unknown options are errors.
#include <lpuppet/core/error.hpp>

#include <array>
#include <cstdlib>
#include <map>
#include <sstream>
#include <set>
#include <string>
#include <vector>

namespace lpuppet::cli {

/// "1 frame", "2 frames": a count with its noun.
inline std::string count_of(long n, const std::string& noun) {
  return std::to_string(n) + " " + noun + (n == 1 ? "" : "s");
}

/// A number as short as it prints (7, 0.5, 1000), for messages.
inline std::string shortest(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

/// A mistake in the command line itself (an unknown, repeated or malformed
/// option, a missing argument): the tool exits with status 2, as for usage.
class UsageError : public Error {
 public:
  using Error::Error;
};

class Args {
 public:
  /// @param valued    options that take a value (without the leading --)
  /// @param switches  options that take none
  Args(int argc, char** argv, int first, std::set<std::string> valued, std::set<std::string> switches)
      : valued_(std::move(valued)), switches_(std::move(switches)) {
    bool options_end = false;
    for (int i = first; i < argc; ++i) {
      const std::string a = argv[i];
      if (options_end) {
        positional_.push_back(a);
        continue;
      }
      if (a == "--") {  // what follows is positional, even if it starts with -
        options_end = true;
        continue;
      }
      if (a == "--help" || a == "-h") {
        help_ = true;
        continue;
      }
      if (a.size() > 1 && a[0] == '-' && a.compare(0, 2, "--") != 0)
        throw UsageError(a, "unknown option (options are --name; use -- before a file name that starts with -)");
      if (a.size() > 2 && a.compare(0, 2, "--") == 0) {
        std::string name = a.substr(2), value;
        const auto eq = name.find('=');
        const bool inline_value = eq != std::string::npos;
        if (inline_value) {
          value = name.substr(eq + 1);
          name = name.substr(0, eq);
        }
        if (flags_.count(name) || values_.count(name)) throw UsageError("--" + name, "is given twice");
        if (switches_.count(name) && !inline_value) {
          flags_.insert(name);
        } else if (switches_.count(name)) {
          throw UsageError("--" + name, "takes no value");
        } else if (valued_.count(name)) {
          if (!inline_value) {
            if (i + 1 >= argc) throw UsageError("--" + name, "needs a value");
            value = argv[++i];
          }
          values_[name] = value;
        } else {
          throw UsageError(a, "unknown option (see --help)");
        }
      } else {
        positional_.push_back(a);
      }
    }
  }
  bool help() const { return help_; }
  bool flag(const std::string& n) const { return flags_.count(n) > 0; }
  bool has(const std::string& n) const { return values_.count(n) > 0; }
  std::string get(const std::string& n, const std::string& fallback = "") const {
    auto it = values_.find(n);
    return it == values_.end() ? fallback : it->second;
  }
  std::string required(const std::string& n) const {
    if (!has(n)) throw UsageError("--" + n, "is required (see --help)");
    return get(n);
  }
  long integer(const std::string& n, long fallback, long lo, long hi) const {
    if (!has(n)) return fallback;
    const std::string s = get(n);
    char* end = nullptr;
    const long v = std::strtol(s.c_str(), &end, 10);
    if (s.empty() || *end != '\0' || v < lo || v > hi)
      throw UsageError("--" + n, "expects a whole number from " + std::to_string(lo) + " to " + std::to_string(hi) +
                                ", got '" + s + "'");
    return v;
  }
  double number(const std::string& n, double fallback, double lo, double hi) const {
    if (!has(n)) return fallback;
    const std::string s = get(n);
    char* end = nullptr;
    const double v = std::strtod(s.c_str(), &end);
    if (s.empty() || *end != '\0' || !(v >= lo && v <= hi))
      throw UsageError("--" + n, "expects a number from " + shortest(lo) + " to " + shortest(hi) + ", got '" +
                                s + "'");
    return v;
  }
  const std::vector<std::string>& positional() const { return positional_; }
  /// Refuses positional arguments (for commands that take none).
  void no_positional() const {
    if (!positional_.empty()) throw UsageError(positional_.front(), "unexpected argument (see --help)");
  }
  /// The value of `n` (or `fallback`), which must be one of `allowed`.
  std::string choice(const std::string& n, const std::string& fallback, const std::vector<std::string>& allowed) const {
    const std::string v = get(n, fallback);
    for (const std::string& a : allowed)
      if (v == a) return v;
    std::string list;
    for (std::size_t i = 0; i < allowed.size(); ++i)
      list += (i == 0 ? "" : i + 1 == allowed.size() ? " or " : ", ") + allowed[i];
    throw UsageError("--" + n, "expects " + list + ", got '" + v + "'");
  }

 private:
  std::set<std::string> valued_, switches_, flags_;
  std::map<std::string, std::string> values_;
  std::vector<std::string> positional_;
  bool help_ = false;
};

/// "R,G,B" with each from 0 to 255 (--background), as [0, 1] per channel.
inline std::array<float, 3> parse_colour(const std::string& s) {
  std::array<float, 3> c{};
  std::stringstream ss(s);
  std::string part;
  int k = 0;
  while (std::getline(ss, part, ',')) {
    char* end = nullptr;
    const long v = std::strtol(part.c_str(), &end, 10);
    if (k >= 3 || part.empty() || *end != '\0' || v < 0 || v > 255)
      throw UsageError("--background", "expects R,G,B with each from 0 to 255, got '" + s + "'");
    c[static_cast<std::size_t>(k++)] = static_cast<float>(v) / 255.f;
  }
  if (k != 3) throw UsageError("--background", "expects R,G,B with each from 0 to 255, got '" + s + "'");
  return c;
}

/// "a,b,c" as its non-empty parts.
inline std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string part;
  while (std::getline(ss, part, ','))
    if (!part.empty()) out.push_back(part);
  return out;
}

}  // namespace lpuppet::cli
