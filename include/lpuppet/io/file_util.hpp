#pragma once
/// @file file_util.hpp
/// Reading whole files with a size limit, and writing files so that nothing
/// half-written is ever left as if it were complete (docs/method.md §10): the bytes go to
/// a temporary sibling which is then renamed into place. Every failure throws
/// lpuppet::Error naming the file.
#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <string>
#include <system_error>
#include <thread>

#include "../core/error.hpp"

namespace lpuppet {
namespace io_detail {

/// "16 MiB" for whole mebibytes, else "N bytes".
inline std::string size_text(std::uintmax_t bytes) {
  if (bytes >= (std::uintmax_t(1) << 20) && bytes % (std::uintmax_t(1) << 20) == 0)
    return std::to_string(bytes >> 20) + " MiB";
  return std::to_string(bytes) + " bytes";
}

/// A name part that is unique within this process and very likely across processes.
inline std::string unique_suffix() {
  static std::atomic<unsigned long long> counter{0};
  const auto now = static_cast<unsigned long long>(std::chrono::steady_clock::now().time_since_epoch().count());
  const auto tid = static_cast<unsigned long long>(std::hash<std::thread::id>()(std::this_thread::get_id()));
  const unsigned long long n = ++counter;
  unsigned long long h = now ^ (tid * 0x9E3779B97F4A7C15ull) ^ (n * 0xC2B2AE3D27D4EB4Full);
  std::string s;
  for (int i = 0; i < 12; ++i, h >>= 5) s += "0123456789abcdefghijklmnopqrstuv"[h & 31u];
  return s + std::to_string(n);
}

/// The whole content of a file.
/// @param max_bytes  larger files are refused (Error "file too large")
inline std::string read_file(const std::string& path,
                             std::uintmax_t max_bytes = std::numeric_limits<std::uintmax_t>::max()) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw Error(path, "file not found");
  if (fs::is_directory(st)) throw Error(path, "is a folder, not a file");
  if (fs::is_regular_file(st)) {
    const std::uintmax_t size = fs::file_size(path, ec);
    if (!ec && size > max_bytes)
      throw Error(path, "file too large (" + std::to_string(size) + " bytes; at most " + size_text(max_bytes) + ")");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path, "cannot read (cannot open the file)");
  std::string out;
  char buf[1 << 16];
  // Read in chunks so that a file growing or a non-regular file still obeys the limit.
  while (in) {
    in.read(buf, sizeof buf);
    const std::streamsize got = in.gcount();
    if (got <= 0) break;
    if (out.size() + static_cast<std::uintmax_t>(got) > max_bytes)
      throw Error(path, "file too large (more than " + size_text(max_bytes) + ")");
    out.append(buf, static_cast<std::size_t>(got));
  }
  if (in.bad()) throw Error(path, "cannot read (read error)");
  return out;
}

/// Writes bytes to `target` directly (no temporary). Errors name `shown`.
inline void write_file_direct(const std::filesystem::path& target, const std::string& bytes, const std::string& shown) {
  std::ofstream out(target, std::ios::binary | std::ios::trunc);
  if (!out) throw Error(shown, "cannot write (cannot create the file)");
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) throw Error(shown, "cannot write (write failed; disk full?)");
}

/// Writes bytes to `path` atomically: a temporary file in the same folder,
/// then a rename over the target (docs/method.md §10: nothing half-written).
inline void write_file_atomic(const std::string& path, const std::string& bytes) {
  namespace fs = std::filesystem;
  const fs::path target(path);
  if (target.filename().empty() || target.filename() == "." || target.filename() == "..")
    throw Error(path, "cannot write (not a file name)");
  std::error_code ec;
  if (fs::is_directory(target, ec)) throw Error(path, "cannot write (a folder of that name exists)");
  const fs::path tmp = target.parent_path() / ("." + target.filename().string() + ".tmp-" + unique_suffix());
  try {
    write_file_direct(tmp, bytes, path);
  } catch (...) {
    fs::remove(tmp, ec);
    throw;
  }
  fs::rename(tmp, target, ec);
  if (ec) {
    std::error_code ignored;
    fs::remove(tmp, ignored);
    throw Error(path, "cannot write (" + ec.message() + ")");
  }
}

}  // namespace io_detail
}  // namespace lpuppet
