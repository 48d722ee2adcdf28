#pragma once
/// @file json_util.hpp
/// JSON reading and writing for the file formats of docs/method.md §10, with
/// nlohmann/json (docs/method.md §10: OpenCV's FileStorage rejects null and \u escapes and
/// cannot write keys such as "arm.L"). Parsing refuses duplicate keys and
/// nesting deeper than 64 levels; checks give one-line messages that name the
/// file, the place (e.g. `layer 'head'`) and the field.
#include <cmath>
#include <cstdio>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "file_util.hpp"

namespace lpuppet {
namespace io_detail {

using json = nlohmann::json;
using ordered_json = nlohmann::ordered_json;

constexpr int kMaxJsonDepth = 64;

/// A string for a message: control characters escaped, at most ~60 bytes.
inline std::string show(const std::string& s) {
  std::string out;
  std::size_t n = 0;
  for (; n < s.size() && out.size() < 60; ++n) {
    const unsigned char c = static_cast<unsigned char>(s[n]);
    if (c < 0x20 || c == 0x7f) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  if (n < s.size()) {
    // Do not cut a UTF-8 sequence in half.
    while (!out.empty() && (static_cast<unsigned char>(out.back()) & 0xC0) == 0x80) out.pop_back();
    if (!out.empty() && (static_cast<unsigned char>(out.back()) & 0xC0) == 0xC0) out.pop_back();
    out += "...";
  }
  return out;
}
inline std::string sq(const std::string& s) { return "'" + show(s) + "'"; }
inline std::string dq(const std::string& s) { return "\"" + show(s) + "\""; }

/// A number for a message ("120", "0.5", "1e+308").
inline std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}
inline std::string point_text(const Vec2d& p) { return "(" + num(p.x()) + ", " + num(p.y()) + ")"; }

/// "null", "a string", "an array", ...
inline std::string type_phrase(const json& j) {
  switch (j.type()) {
    case json::value_t::null: return "null";
    case json::value_t::boolean: return "a boolean";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
    case json::value_t::number_float: return "a number";
    case json::value_t::string: return "a string";
    case json::value_t::array: return "an array";
    case json::value_t::object: return "an object";
    default: return "not a JSON value";
  }
}

/// `s` with bytes that are not valid UTF-8 written as \xNN (nlohmann's
/// parse errors quote the raw input they last read).
inline std::string printable(const std::string& s) {
  std::string out;
  for (std::size_t i = 0; i < s.size();) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    std::size_t n = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xE ? 3 : (c >> 3) == 0x1E ? 4 : 0;
    for (std::size_t k = 1; n && k < n; ++k)
      if (i + k >= s.size() || (static_cast<unsigned char>(s[i + k]) & 0xC0) != 0x80) n = 0;
    if (n == 0) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", c);
      out += buf;
      ++i;
    } else {
      out.append(s, i, n);
      i += n;
    }
  }
  return out;
}

/// Parses JSON text; errors name `file`, with nlohmann's position for syntax errors.
inline json parse_json_text(const std::string& text, const std::string& file) {
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) throw Error(file, "empty file (expected JSON)");
  std::vector<std::set<std::string>> keys;  // keys seen in each open object
  const json::parser_callback_t callback = [&](int depth, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        if (depth >= kMaxJsonDepth)
          throw Error(file, "invalid JSON: nested more than " + std::to_string(kMaxJsonDepth) + " levels deep");
        if (event == json::parse_event_t::object_start) keys.emplace_back();
        break;
      case json::parse_event_t::object_end:
        if (!keys.empty()) keys.pop_back();
        break;
      case json::parse_event_t::key:
        if (!keys.empty() && parsed.is_string() && !keys.back().insert(parsed.get<std::string>()).second)
          throw Error(file, "invalid JSON: duplicate field " + dq(parsed.get<std::string>()) + " in one object");
        break;
      default: break;
    }
    return true;
  };
  try {
    return json::parse(text, callback, /*allow_exceptions=*/true, /*ignore_comments=*/false);
  } catch (const json::parse_error& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "invalid JSON: " + printable(what) + " (byte " + std::to_string(e.byte) + ")");
  } catch (const json::exception& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "invalid JSON: " + printable(what));
  }
}

/// Reads and parses a JSON file of at most `max_bytes`.
inline json parse_json_file(const std::string& file, std::uintmax_t max_bytes) {
  return parse_json_text(read_file(file, max_bytes), file);
}

/// Where a check happens: the file and a place inside it (`layer 'head'`, may be empty).
struct Where {
  std::string file;
  std::string place;
  Where at(const std::string& sub) const { return Where{file, place.empty() ? sub : place + ": " + sub}; }
  Error fail(const std::string& problem) const { return Error(file, place.empty() ? problem : place + ": " + problem); }
};

/// Requires an object whose keys are all in `allowed`; names the first unknown one.
inline void check_object(const json& j, std::initializer_list<const char*> allowed, const Where& w,
                         const std::string& what) {
  if (!j.is_object()) throw w.fail(what + " must be an object, not " + type_phrase(j));
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool known = false;
    for (const char* a : allowed) known = known || it.key() == a;
    if (!known) {
      std::string list;
      for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
      throw w.fail("unknown field " + dq(it.key()) + " (expected " + list + ")");
    }
  }
}

/// The value of a required field.
inline const json& required(const json& obj, const char* key, const Where& w) {
  const auto it = obj.find(key);
  if (it == obj.end()) throw w.fail(std::string("missing field \"") + key + "\"");
  return *it;
}
/// The value of an optional field, or nullptr.
inline const json* optional(const json& obj, const char* key) {
  const auto it = obj.find(key);
  return it == obj.end() ? nullptr : &*it;
}

inline std::string get_string(const json& j, const char* field, const Where& w) {
  if (!j.is_string()) throw w.fail(std::string("field \"") + field + "\" must be a string, not " + type_phrase(j));
  return j.get<std::string>();
}

/// A finite number with |v| <= limit.
inline double get_number(const json& j, const std::string& field, const Where& w, double limit = 1e9) {
  if (!j.is_number()) throw w.fail(field + " must be a number, not " + type_phrase(j));
  const double v = j.get<double>();
  if (!std::isfinite(v) || std::abs(v) > limit)
    throw w.fail(field + " is " + num(v) + ", out of range (at most " + num(limit) + " in magnitude)");
  return v;
}

/// An integer-valued number within ±limit (3.0 is accepted as 3).
inline int get_int(const json& j, const std::string& field, const Where& w, double limit) {
  if (!j.is_number()) throw w.fail(field + " must be an integer, not " + type_phrase(j));
  const double v = j.get<double>();
  if (!std::isfinite(v) || v != std::floor(v)) throw w.fail(field + " must be an integer, not " + j.dump());
  if (std::abs(v) > limit) throw w.fail(field + " is " + num(v) + ", out of range (at most " + num(limit) + " in magnitude)");
  return static_cast<int>(v);
}

/// An [x, y] point of finite numbers.
inline Vec2d get_point(const json& j, const std::string& field, const Where& w, double limit = 1e9) {
  if (!j.is_array() || j.size() != 2 || !j[0].is_number() || !j[1].is_number())
    throw w.fail(field + " must be [x, y] (two numbers), not " + (j.is_array() ? show(j.dump()) : type_phrase(j)));
  return Vec2d(get_number(j[0], field + " x", w, limit), get_number(j[1], field + " y", w, limit));
}

// ---- writing -------------------------------------------------------------------

/// One JSON value on one line, with a space after ',' and ':'.
inline std::string dump_inline(const ordered_json& j) {
  if (j.is_array()) {
    std::string s = "[";
    for (std::size_t i = 0; i < j.size(); ++i) s += (i ? ", " : "") + dump_inline(j[i]);
    return s + "]";
  }
  if (j.is_object()) {
    std::string s = "{";
    bool first = true;
    for (auto it = j.begin(); it != j.end(); ++it, first = false)
      s += (first ? "" : ", ") + ordered_json(it.key()).dump() + ": " + dump_inline(it.value());
    return s + "}";
  }
  return j.dump();
}

/// Readable JSON: containers that fit in 100 columns on one line, others one item per line.
inline void dump_pretty(const ordered_json& j, std::string& out, int indent) {
  const std::string flat = dump_inline(j);
  if ((!j.is_array() && !j.is_object()) || j.empty() || (indent > 0 && flat.size() + indent <= 100)) {
    out += flat;
    return;
  }
  const std::string pad(static_cast<std::size_t>(indent) + 2, ' ');
  out += j.is_array() ? "[\n" : "{\n";
  bool first = true;
  for (auto it = j.begin(); it != j.end(); ++it, first = false) {
    out += (first ? "" : ",\n") + pad;
    if (j.is_object()) out += ordered_json(it.key()).dump() + ": ";
    dump_pretty(it.value(), out, indent + 2);
  }
  out += "\n" + std::string(static_cast<std::size_t>(indent), ' ') + (j.is_array() ? "]" : "}");
}

/// The text of a JSON document for `file`; errors (e.g. invalid UTF-8 in a name) name it.
inline std::string json_text(const ordered_json& j, const std::string& file) {
  try {
    std::string out;
    dump_pretty(j, out, 0);
    return out + "\n";
  } catch (const json::exception& e) {
    std::string what = e.what();
    const std::size_t p = what.find("] ");
    if (what.compare(0, 1, "[") == 0 && p != std::string::npos) what = what.substr(p + 2);
    throw Error(file, "cannot write: " + what);
  }
}

/// A finite number for writing; NaN or inf would be written as null.
inline double finite_for_writing(double v, const Where& w, const std::string& what) {
  if (!std::isfinite(v)) throw w.fail("cannot write " + what + ": it is " + num(v) + " (not finite)");
  return v;
}

}  // namespace io_detail
}  // namespace lpuppet
