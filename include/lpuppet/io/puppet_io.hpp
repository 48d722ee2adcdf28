#pragma once
/// @file puppet_io.hpp
/// The puppet folder of docs/method.md §10: `puppet.json` plus one RGBA PNG per layer,
/// all the size of the reference frame.
///
///   {"layers": [{"name": "torso", "image": "torso.png", "depth": 3, "parent": "",
///                "handles": [[120, 200], [130, 260]]},
///               {"name": "head", "image": "head.png", "depth": 1, "parent": "torso",
///                "handles": [[125, 110]], "joints": [{"at": [124, 150], "type": "hinge"}]}]}
///
/// read_puppet() parses and validates it (every problem a one-line
/// lpuppet::Error naming puppet.json or the PNG); load_puppet() also meshes it
/// (model/build.hpp); save_puppet() writes it back atomically (a temporary
/// sibling folder renamed into place).
#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <string>
#include <system_error>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../core/image.hpp"
#include "../model/puppet.hpp"
#include "file_util.hpp"
#include "image_io.hpp"
#include "json_util.hpp"

namespace lpuppet {

namespace io_detail {

constexpr std::uintmax_t kMaxPuppetJsonBytes = std::uintmax_t(16) << 20;  ///< puppet.json larger than 16 MiB is refused
constexpr double kMaxDepth = 1e6;                                          ///< |depth| bound
constexpr double kJointReach = 3.0;   ///< docs/method.md §2/§6: a joint lies within 3 px of opaque pixels of both layers
constexpr int kMaxLayers = 255;       ///< docs/method.md §10: labels are 8-bit, k = 1 + layer index
constexpr int kMinCanvasSide = 8;     ///< layer images smaller than this on a side are refused (too small to mesh and fit)
/// Layer images larger than this are refused, as frames are (io/frame_io.hpp, kMaxFramePixels): the fit's memory grows with the area.
constexpr std::uint64_t kMaxCanvasPixels = std::uint64_t(2048) * 2048;
constexpr double kMinHandleGap = 1.0; ///< handles of one layer closer than this coincide

/// A relative plain file name inside the puppet folder: no folder part, not
/// absolute, no "..", no control characters, not puppet.json itself.
inline bool plain_file_name(const std::string& s) {
  if (s.empty() || s == "." || s == "..") return false;
  for (char c : s)
    if (c == '/' || c == '\\' || static_cast<unsigned char>(c) < 0x20) return false;
  if (s.size() >= 2 && s[1] == ':') return false;  // "C:head.png"
  std::string lower = s;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return lower != "puppet.json";
}

/// ASCII lower case, to catch names that collide on case-insensitive file systems.
inline std::string fold_case(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

inline bool has_control_char(const std::string& s) {
  for (char c : s)
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) return true;
  return false;
}

/// A layer as written in puppet.json, before the images are loaded.
struct LayerSpec {
  std::string name, image, parent;
  int depth = 0;
  std::vector<Vec2d> handles;
  std::vector<Joint> joints;
};

inline LayerSpec parse_layer(const json& j, std::size_t index, const Where& file) {
  Where w = file.at("layers[" + std::to_string(index) + "]");
  if (!j.is_object()) throw w.fail("a layer must be an object, not " + type_phrase(j));
  LayerSpec s;
  // The name first, so that every later message can say `layer 'head'`.
  s.name = get_string(required(j, "name", w), "name", w);
  if (s.name.empty()) throw w.fail("field \"name\" is empty");
  if (has_control_char(s.name)) throw w.fail("field \"name\" contains control characters");
  w = file.at("layer " + sq(s.name));
  check_object(j, {"name", "image", "depth", "parent", "handles", "joints"}, w, "a layer");

  s.image = get_string(required(j, "image", w), "image", w);
  if (!plain_file_name(s.image))
    throw w.fail("field \"image\" must be a plain file name inside the puppet folder (no folders, no \"..\"), not " +
                 dq(s.image));
  s.depth = get_int(required(j, "depth", w), "field \"depth\"", w, kMaxDepth);
  s.parent = get_string(required(j, "parent", w), "parent", w);

  const json& handles = required(j, "handles", w);
  if (!handles.is_array())
    throw w.fail("field \"handles\" must be an array of [x, y] points, not " + type_phrase(handles));
  if (handles.empty()) throw w.fail("no handles (field \"handles\" is empty; a layer needs at least one)");
  for (std::size_t i = 0; i < handles.size(); ++i)
    s.handles.push_back(get_point(handles[i], "handles[" + std::to_string(i) + "]", w,
                                  std::numeric_limits<double>::max()));

  if (const json* joints = optional(j, "joints")) {
    if (!joints->is_array())
      throw w.fail("field \"joints\" must be an array of {\"at\": [x, y], \"type\": ...}, not " + type_phrase(*joints));
    for (std::size_t i = 0; i < joints->size(); ++i) {
      const json& jj = (*joints)[i];
      const Where wj = w.at("joints[" + std::to_string(i) + "]");
      check_object(jj, {"at", "type"}, wj, "a joint");
      Joint joint;
      joint.at = get_point(required(jj, "at", wj), "field \"at\"", wj, std::numeric_limits<double>::max());
      const std::string type = get_string(required(jj, "type", wj), "type", wj);
      if (type == "hinge")
        joint.type = JointType::hinge;
      else if (type == "welded")
        joint.type = JointType::welded;
      else
        throw wj.fail("unknown joint type " + dq(type) + " (expected \"hinge\" or \"welded\")");
      s.joints.push_back(joint);
    }
  }
  return s;
}

/// Parent indices from parent names; checks the layers form one tree (docs/method.md §2).
inline std::vector<int> resolve_tree(const std::vector<LayerSpec>& specs, const Where& file) {
  const int n = static_cast<int>(specs.size());
  std::map<std::string, int> index;
  std::map<std::string, int> images;
  for (int i = 0; i < n; ++i) {
    const auto [it, fresh] = index.emplace(specs[i].name, i);
    if (!fresh)
      throw file.fail("duplicate layer name " + sq(specs[i].name) + " (layers[" + std::to_string(it->second) +
                      "] and layers[" + std::to_string(i) + "])");
    const auto [im, fresh_image] = images.emplace(fold_case(specs[i].image), i);
    if (!fresh_image)
      throw file.fail("layers " + sq(specs[im->second].name) + " and " + sq(specs[i].name) + " use the same image " +
                      dq(specs[i].image) + " (each layer needs its own PNG)");
  }
  std::vector<int> parent(static_cast<std::size_t>(n), -1);
  std::vector<int> roots;
  for (int i = 0; i < n; ++i) {
    const LayerSpec& s = specs[i];
    const Where w = file.at("layer " + sq(s.name));
    if (s.parent.empty()) {
      roots.push_back(i);
      if (!s.joints.empty())
        throw w.fail("is the root (parent \"\") but has joints; only a child has joints to its parent");
      continue;
    }
    const auto it = index.find(s.parent);
    if (it == index.end()) throw w.fail("unknown parent " + sq(s.parent) + " (no layer has that name)");
    if (it->second == i) throw w.fail("is its own parent");
    parent[i] = it->second;
  }
  if (roots.empty()) throw file.fail("no root layer: every layer has a parent (the root has \"parent\": \"\")");
  if (roots.size() > 1)
    throw file.fail("more than one root layer (" + sq(specs[roots[0]].name) + " and " + sq(specs[roots[1]].name) +
                    " have \"parent\": \"\"); a puppet is one tree");
  // With one root, a layer that does not reach it within n steps is on a cycle.
  for (int i = 0; i < n; ++i) {
    int k = i, steps = 0;
    while (k >= 0 && steps <= n) k = parent[k], ++steps;
    if (k < 0) continue;
    // Walk into the cycle, then list it.
    k = i;
    for (int s = 0; s < n; ++s) k = parent[k];
    std::string cycle = sq(specs[k].name);
    for (int m = parent[k]; ; m = parent[m]) {
      cycle += " -> " + sq(specs[m].name);
      if (m == k) break;
    }
    throw file.fail("the parents form a cycle: " + cycle);
  }
  return parent;
}

/// Distance from p to the nearest opaque pixel centre, if within `reach`; else +inf.
inline double distance_to_opaque(const Mask& alpha, const Vec2d& p, double reach) {
  const double inf = std::numeric_limits<double>::infinity();
  if (!(p.x() > -reach - 1 && p.y() > -reach - 1 && p.x() < alpha.width + reach && p.y() < alpha.height + reach))
    return inf;
  const int x0 = std::max(0, static_cast<int>(std::ceil(p.x() - reach)));
  const int x1 = std::min(alpha.width - 1, static_cast<int>(std::floor(p.x() + reach)));
  const int y0 = std::max(0, static_cast<int>(std::ceil(p.y() - reach)));
  const int y1 = std::min(alpha.height - 1, static_cast<int>(std::floor(p.y() + reach)));
  double best = inf;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x)
      if (opaque(alpha, x, y)) best = std::min(best, (Vec2d(x, y) - p).squaredNorm());
  return std::sqrt(best);
}

inline Puppet read_puppet_checked(const std::string& dir, const std::string& file) {
  namespace fs = std::filesystem;
  const Where where{file, ""};
  const json doc = parse_json_file(file, kMaxPuppetJsonBytes);
  if (!doc.is_object()) throw where.fail("the top level must be a JSON object {\"layers\": [...]}, not " + type_phrase(doc));
  check_object(doc, {"layers"}, where, "the top level");
  const json& layers = required(doc, "layers", where);
  if (!layers.is_array()) throw where.fail("field \"layers\" must be an array, not " + type_phrase(layers));
  if (layers.empty()) throw where.fail("no layers (field \"layers\" is empty)");
  if (layers.size() > static_cast<std::size_t>(kMaxLayers))
    throw where.fail("too many layers (" + std::to_string(layers.size()) + "; at most " + std::to_string(kMaxLayers) +
                     ", as labels are 8-bit)");
  std::vector<LayerSpec> specs;
  for (std::size_t i = 0; i < layers.size(); ++i) specs.push_back(parse_layer(layers[i], i, where));
  const std::vector<int> parent = resolve_tree(specs, where);

  Puppet puppet;
  puppet.layers.resize(specs.size());
  std::string first_png, first_name;
  for (std::size_t i = 0; i < specs.size(); ++i) {
    LayerSpec& s = specs[i];
    Layer& l = puppet.layers[i];
    const std::string png = (fs::path(dir) / s.image).string();
    const std::string who = "layer " + sq(s.name);
    try {
      const auto [hw, hh] = png_file_size(png);  // refused before decoding: a small file can claim a giant image
      if (hw * hh > kMaxCanvasPixels)
        throw Error(png, "image is " + std::to_string(hw) + "x" + std::to_string(hh) +
                             " px; a puppet is at most 4.2 million pixels (2048x2048): scale it down");
      read_rgba(png, l.texture, l.alpha);
      if (static_cast<std::uint64_t>(l.alpha.width) * static_cast<std::uint64_t>(l.alpha.height) > kMaxCanvasPixels)
        throw Error(png, "image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                             " px; a puppet is at most 4.2 million pixels (2048x2048): scale it down");
    } catch (const Error& e) {
      throw Error(e.file(), who + ": " + e.problem());
    }
    if (i == 0) {
      if (l.alpha.width < kMinCanvasSide || l.alpha.height < kMinCanvasSide)
        throw Error(png, who + ": image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                             " px, too small for a puppet: layer images must be at least " +
                             std::to_string(kMinCanvasSide) + " px on a side");
      puppet.width = l.alpha.width;
      puppet.height = l.alpha.height;
      first_png = s.image;
      first_name = s.name;
    } else if (l.alpha.width != puppet.width || l.alpha.height != puppet.height) {
      throw Error(png, who + ": image is " + std::to_string(l.alpha.width) + "x" + std::to_string(l.alpha.height) +
                           " but " + first_png + " (layer " + sq(first_name) + ") is " +
                           std::to_string(puppet.width) + "x" + std::to_string(puppet.height) +
                           "; all layer images must be the size of the reference frame");
    }
    l.textured = Mask(l.alpha.width, l.alpha.height, 1, 0);
    bool any = false;
    for (std::size_t k = 0; k < l.alpha.data.size(); ++k)
      if (l.alpha.data[k] >= 128) l.textured.data[k] = 255, any = true;
    if (!any) throw Error(png, who + " has no opaque pixel (alpha >= 128)");
    l.name = std::move(s.name);
    l.image = std::move(s.image);
    l.depth = s.depth;
    l.parent = parent[i];
    l.handles = std::move(s.handles);
    l.joints = std::move(s.joints);
  }

  // Handles: on an opaque pixel of their layer (the nearest pixel centre).
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    for (int h = 0; h < l.handle_count(); ++h) {
      const Vec2d p = l.handles[h];
      const std::string what = "handle " + std::to_string(h) + " at " + point_text(p);
      if (!(p.x() >= -0.5 && p.y() >= -0.5 && p.x() < puppet.width - 0.5 && p.y() < puppet.height - 0.5))
        throw w.fail(what + " is outside the " + std::to_string(puppet.width) + "x" + std::to_string(puppet.height) +
                     " image");
      const int x = static_cast<int>(std::floor(p.x() + 0.5)), y = static_cast<int>(std::floor(p.y() + 0.5));
      if (!opaque(l.alpha, x, y))
        throw w.fail(what + " is not on an opaque pixel of " + l.image + " (alpha " + std::to_string(l.alpha(x, y)) +
                     " < 128 at pixel " + std::to_string(x) + ", " + std::to_string(y) + ")");
      for (int g = 0; g < h; ++g)
        if ((l.handles[g] - p).norm() < kMinHandleGap)
          throw w.fail("handles " + std::to_string(g) + " and " + std::to_string(h) + " coincide (less than " +
                       num(kMinHandleGap) + " px apart)");
    }
  }
  // Joints: within 3 px of opaque pixels of both the layer and its parent (docs/method.md §10).
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    for (std::size_t k = 0; k < l.joints.size(); ++k) {
      const Vec2d p = l.joints[k].at;
      const Layer* par = &puppet.layers[static_cast<std::size_t>(l.parent)];
      for (const Layer* on : {&l, par}) {
        if (distance_to_opaque(on->alpha, p, kJointReach) <= kJointReach) continue;
        throw w.fail("joint " + std::to_string(k) + " at " + point_text(p) + " is more than " + num(kJointReach) +
                     " px from every opaque pixel of " + (on == &l ? "its own layer" : "its parent " + sq(on->name)) +
                     " (" + on->image + ")");
      }
    }
  }
  puppet.centroid = opaque_centroid(puppet);
  return puppet;
}

}  // namespace io_detail

/// Reads and validates DIR/puppet.json and its layer PNGs (docs/method.md §10). Sets
/// texture, alpha, textured (= opaque pixels), width/height, parent indices
/// and the centroid; does not mesh (see load_puppet / build_puppet).
/// Throws lpuppet::Error naming puppet.json or the PNG and the problem.
inline Puppet read_puppet(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    throw Error(dir, fs::exists(dir, ec) ? "not a folder (a puppet is a folder with puppet.json)"
                                         : "puppet folder not found");
  const std::string file = (fs::path(dir) / "puppet.json").string();
  try {
    return io_detail::read_puppet_checked(dir, file);
  } catch (const io_detail::json::exception& e) {  // a check missed above: still one clear line
    throw Error(file, std::string("invalid content: ") + e.what());
  } catch (const fs::filesystem_error& e) {
    throw Error(file, std::string("cannot read: ") + e.what());
  }
}

/// Writes a puppet folder that read_puppet() reads back with the same names,
/// depths, parents, handles, joints and pixels. Where texture completion
/// (docs/method.md §7.7) marked pixels textured that are not opaque, they are written
/// opaque, so the grown puppet is what is saved. The folder is written as a
/// temporary sibling and renamed into place; an existing DIR is replaced only
/// if it is empty or holds a puppet.json.
inline void save_puppet(const Puppet& puppet, const std::string& dir) {
  namespace fs = std::filesystem;
  using namespace io_detail;
  const Where where{dir, ""};
  // Check what will be written (read_puppet() must read it back).
  if (puppet.layers.empty()) throw where.fail("cannot write a puppet without layers");
  if (puppet.layer_count() > kMaxLayers) throw where.fail("cannot write more than 255 layers");
  std::map<std::string, int> names, images;
  int roots = 0;
  for (int i = 0; i < puppet.layer_count(); ++i) {
    const Layer& l = puppet.layers[i];
    const Where w = where.at("layer " + sq(l.name));
    if (l.name.empty() || has_control_char(l.name)) throw w.fail("cannot write: the layer name is empty or has control characters");
    if (!names.emplace(l.name, i).second) throw w.fail("cannot write: duplicate layer name");
    if (!plain_file_name(l.image)) throw w.fail("cannot write: image " + dq(l.image) + " is not a plain file name");
    if (!images.emplace(fold_case(l.image), i).second) throw w.fail("cannot write: image " + dq(l.image) + " is used twice");
    if (l.parent < -1 || l.parent >= puppet.layer_count() || l.parent == i) throw w.fail("cannot write: bad parent index");
    roots += l.parent < 0;
    if (l.parent < 0 && !l.joints.empty()) throw w.fail("cannot write: the root layer has joints");
    if (l.handles.empty()) throw w.fail("cannot write: the layer has no handle");
    if (l.texture.width != puppet.width || l.texture.height != puppet.height || l.texture.channels != 3 ||
        l.alpha.width != puppet.width || l.alpha.height != puppet.height || l.alpha.channels != 1)
      throw w.fail("cannot write: texture or alpha is not " + std::to_string(puppet.width) + "x" +
                   std::to_string(puppet.height) + " (RGB and 1-channel alpha)");
    if (std::abs(l.depth) > kMaxDepth) throw w.fail("cannot write: depth out of range");
  }
  if (roots != 1) throw where.fail("cannot write: a puppet needs exactly one root layer");

  ordered_json doc;
  doc["layers"] = ordered_json::array();
  for (const Layer& l : puppet.layers) {
    const Where w = where.at("layer " + sq(l.name));
    ordered_json jl;
    jl["name"] = l.name;
    jl["image"] = l.image;
    jl["depth"] = l.depth;
    jl["parent"] = l.parent < 0 ? std::string() : puppet.layers[static_cast<std::size_t>(l.parent)].name;
    jl["handles"] = ordered_json::array();
    for (const Vec2d& h : l.handles)
      jl["handles"].push_back({finite_for_writing(h.x(), w, "a handle"), finite_for_writing(h.y(), w, "a handle")});
    if (!l.joints.empty()) {
      jl["joints"] = ordered_json::array();
      for (const Joint& j : l.joints) {
        ordered_json jj;
        jj["at"] = {finite_for_writing(j.at.x(), w, "a joint"), finite_for_writing(j.at.y(), w, "a joint")};
        jj["type"] = to_string(j.type);
        jl["joints"].push_back(jj);
      }
    }
    doc["layers"].push_back(jl);
  }

  // Where the folder goes: DIR with any trailing separator removed.
  std::error_code ec;
  fs::path target = fs::absolute(fs::path(dir), ec);
  if (ec) throw where.fail("cannot write (" + ec.message() + ")");
  target = target.lexically_normal();
  if (target.filename().empty()) target = target.parent_path();
  if (target.filename().empty() || target.filename() == "." || target.filename() == "..")
    throw where.fail("cannot write a puppet to this path");
  const std::string json_file = (fs::path(dir) / "puppet.json").string();
  const std::string text = json_text(doc, json_file);  // before touching the disk

  const fs::path parent_dir = target.parent_path();
  fs::create_directories(parent_dir, ec);
  if (!fs::is_directory(parent_dir, ec)) throw where.fail("cannot write (cannot create " + parent_dir.string() + ")");
  const bool exists = fs::exists(target, ec);
  if (exists) {
    if (!fs::is_directory(target, ec)) throw where.fail("cannot write: exists and is not a folder");
    const bool empty = fs::is_empty(target, ec);
    if (!empty && !fs::exists(target / "puppet.json", ec))
      throw where.fail("cannot write: the folder exists and is not a puppet (no puppet.json); refusing to replace it");
  }
  const std::string stem = "." + target.filename().string();
  const fs::path tmp = parent_dir / (stem + ".tmp-" + unique_suffix());
  if (!fs::create_directory(tmp, ec) || ec) throw where.fail("cannot write (cannot create a folder in " + parent_dir.string() + ")");
  try {
    for (const Layer& l : puppet.layers) {
      const std::string shown = (fs::path(dir) / l.image).string();
      Mask alpha = l.alpha;
      if (!l.textured.empty() && l.textured.width == l.alpha.width && l.textured.height == l.alpha.height)
        for (std::size_t k = 0; k < alpha.data.size(); ++k)
          if (l.textured.data[k] != 0 && alpha.data[k] < 128) alpha.data[k] = 255;
      write_file_direct(tmp / l.image, encode_rgba_png(shown, l.texture, alpha), shown);
    }
    write_file_direct(tmp / "puppet.json", text, json_file);
  } catch (...) {
    fs::remove_all(tmp, ec);
    throw;
  }
  // Swap into place: the old folder aside, the new one in, the old one removed.
  if (exists) {
    const fs::path old = parent_dir / (stem + ".old-" + unique_suffix());
    fs::rename(target, old, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (cannot move the existing folder aside: " + why + ")");
    }
    fs::rename(tmp, target, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::rename(old, target, ec);
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (" + why + ")");
    }
    fs::remove_all(old, ec);
  } else {
    fs::rename(tmp, target, ec);
    if (ec) {
      const std::string why = ec.message();
      fs::remove_all(tmp, ec);
      throw where.fail("cannot write (" + why + ")");
    }
  }
}

}  // namespace lpuppet

// ---- load_puppet: read + mesh (needs the model stage) ----------------------------
#include "../model/build.hpp"

namespace lpuppet {

/// read_puppet() followed by build_puppet(): meshes and skinning weights (docs/method.md §2).
inline Puppet load_puppet(const std::string& dir, const BuildOptions& options = {}) {
  Puppet puppet = read_puppet(dir);
  build_puppet(puppet, options);
  return puppet;
}

}  // namespace lpuppet
