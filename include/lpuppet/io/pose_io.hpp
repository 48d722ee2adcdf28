#pragma once
/// @file pose_io.hpp
/// Poses as JSON (docs/method.md §10): one pose is {"scale": s, "layers": {"torso":
/// [[θ, tx, ty], ...], ...}}; poses.json is {"frames": [{"image", "parent",
/// "scale", "layers", "energy", "confidence", "seconds"}, ...]}. Also the
/// points of `--track` (POINTS.json, {"points": [{"layer": "head", "at": [x, y]}]})
/// and tracks.json ({"frames": [{"image": ..., "points": [[x, y], ...]}]}).
/// Reading validates and throws lpuppet::Error naming the file and the field;
/// writing is atomic.
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/geometry.hpp"
#include "../model/pose.hpp"
#include "../model/puppet.hpp"
#include "file_util.hpp"
#include "json_util.hpp"

namespace lpuppet {

/// One fitted frame of poses.json (docs/method.md §10).
struct PoseFrame {
  std::string image;     ///< the frame's file name
  std::string parent;    ///< the frame it started from; "" for the reference pose
  Pose pose;
  double energy = 0;
  double confidence = 0; ///< in [0, 1]
  double seconds = 0;
};

/// A point to track (docs/method.md §10 POINTS.json): a layer and a reference point on it.
struct TrackPoint {
  int layer = -1;
  Vec2d at = Vec2d::Zero();
};

/// One frame of tracks.json: where the track points landed, in POINTS.json order.
struct TrackFrame {
  std::string image;
  std::vector<Vec2d> points;
};

namespace io_detail {

constexpr std::uintmax_t kMaxPosesBytes = std::uintmax_t(256) << 20;  ///< poses.json / tracks.json limit
constexpr std::uintmax_t kMaxPointsBytes = std::uintmax_t(16) << 20;  ///< POINTS.json limit
constexpr double kMaxPoseValue = 1e6;    ///< |θ|, |t| bound: beyond it a pose is absurd
constexpr double kMinScale = 1e-3, kMaxScale = 1e3;

template <class J>
J pose_json(const Puppet& puppet, const Pose& pose, const Where& w) {
  if (!pose.fits(puppet)) throw w.fail("cannot write: the pose does not fit the puppet (layer or handle count)");
  J j;
  j["scale"] = finite_for_writing(pose.scale, w, "the scale");
  J layers = J::object();
  for (int l = 0; l < puppet.layer_count(); ++l) {
    const Where wl = w.at("layer " + sq(puppet.layers[l].name));
    J handles = J::array();
    const Eigen::VectorXd& p = pose.layers[static_cast<std::size_t>(l)];
    for (Eigen::Index h = 0; 3 * h + 2 < p.size(); ++h)
      handles.push_back({finite_for_writing(p[3 * h], wl, "θ"), finite_for_writing(p[3 * h + 1], wl, "tx"),
                         finite_for_writing(p[3 * h + 2], wl, "ty")});
    layers[puppet.layers[l].name] = handles;
  }
  j["layers"] = layers;
  return j;
}

/// The pose in a JSON object with "layers" and optionally "scale" (default 1; other keys are the caller's).
inline Pose parse_pose(const Puppet& puppet, const json& j, const Where& w) {
  Pose pose;
  const json* scale = optional(j, "scale");
  pose.scale = scale ? get_number(*scale, "field \"scale\"", w, kMaxScale) : 1.0;  // default: the reference scale
  if (pose.scale < kMinScale) throw w.fail("field \"scale\" is " + num(pose.scale) + "; it must be at least " + num(kMinScale));
  const json& layers = required(j, "layers", w);
  if (!layers.is_object())
    throw w.fail("field \"layers\" must be an object {\"layer name\": [[θ, tx, ty], ...]}, not " + type_phrase(layers));
  for (auto it = layers.begin(); it != layers.end(); ++it)
    if (puppet.find_layer(it.key()) < 0) throw w.fail("field \"layers\" names an unknown layer " + sq(it.key()));
  for (const Layer& l : puppet.layers) {
    const auto it = layers.find(l.name);
    if (it == layers.end()) throw w.fail("field \"layers\" is missing layer " + sq(l.name));
    const Where wl = w.at("layer " + sq(l.name));
    if (!it->is_array()) throw wl.fail("must be an array of [θ, tx, ty], not " + type_phrase(*it));
    if (it->size() != static_cast<std::size_t>(l.handle_count()))
      throw wl.fail(std::to_string(it->size()) + " handle transforms given, the puppet has " +
                    std::to_string(l.handle_count()) + " handles");
    Eigen::VectorXd p(l.parameter_count());
    for (int h = 0; h < l.handle_count(); ++h) {
      const json& t = (*it)[static_cast<std::size_t>(h)];
      const std::string what = "handle " + std::to_string(h);
      if (!t.is_array() || t.size() != 3)
        throw wl.fail(what + " must be [θ, tx, ty] (three numbers), not " + (t.is_array() ? show(t.dump()) : type_phrase(t)));
      p[3 * h] = get_number(t[0], what + " θ", wl, kMaxPoseValue);
      p[3 * h + 1] = get_number(t[1], what + " tx", wl, kMaxPoseValue);
      p[3 * h + 2] = get_number(t[2], what + " ty", wl, kMaxPoseValue);
    }
    pose.layers.push_back(p);
  }
  return pose;
}

/// Wraps a nlohmann exception a check missed as a one-line Error naming the file.
template <class F>
auto with_json_errors(const std::string& file, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const json::exception& e) {
    throw Error(file, std::string("invalid content: ") + e.what());
  }
}

}  // namespace io_detail

/// {"scale": s, "layers": {"torso": [[θ, tx, ty], ...], ...}} (docs/method.md §10).
/// Throws lpuppet::Error if the pose does not fit the puppet or is not finite.
inline nlohmann::json pose_to_json(const Puppet& puppet, const Pose& pose) {
  return io_detail::pose_json<nlohmann::json>(puppet, pose, io_detail::Where{"", "pose"});
}

/// The pose in `j` (an object with "scale" and "layers" and no other field),
/// validated against the puppet: every layer present, the right handle count,
/// finite numbers. @param file  named in errors
inline Pose pose_from_json(const Puppet& puppet, const nlohmann::json& j, const std::string& file) {
  const io_detail::Where w{file, ""};
  io_detail::check_object(j, {"scale", "layers"}, w, "a pose");
  return io_detail::with_json_errors(file, [&] { return io_detail::parse_pose(puppet, j, w); });
}

/// Reads poses.json (docs/method.md §10). "image" and "layers" are required; "scale"
/// (default 1), "parent" (default ""), "energy", "confidence" (in [0, 1]) and
/// "seconds" are optional, so that a pose can be written by hand.
inline std::vector<PoseFrame> read_poses(const std::string& path, const Puppet& puppet) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPosesBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"frames"}, where, "the top level");
    const json& frames = required(doc, "frames", where);
    if (!frames.is_array()) throw where.fail("field \"frames\" must be an array, not " + type_phrase(frames));
    std::vector<PoseFrame> out;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const json& f = frames[i];
      Where w = where.at("frames[" + std::to_string(i) + "]");
      if (!f.is_object()) throw w.fail("a frame must be an object, not " + type_phrase(f));
      PoseFrame frame;
      frame.image = get_string(required(f, "image", w), "image", w);
      w = where.at("frames[" + std::to_string(i) + "] (" + show(frame.image) + ")");
      check_object(f, {"image", "parent", "scale", "layers", "energy", "confidence", "seconds"}, w, "a frame");
      if (const json* p = optional(f, "parent")) frame.parent = get_string(*p, "parent", w);
      frame.pose = parse_pose(puppet, f, w);
      if (const json* e = optional(f, "energy")) frame.energy = get_number(*e, "field \"energy\"", w, 1e300);
      if (const json* c = optional(f, "confidence")) {
        frame.confidence = get_number(*c, "field \"confidence\"", w, 1e300);
        if (frame.confidence < 0 || frame.confidence > 1)
          throw w.fail("field \"confidence\" is " + num(frame.confidence) + ", not in [0, 1]");
      }
      if (const json* s = optional(f, "seconds")) {
        frame.seconds = get_number(*s, "field \"seconds\"", w, 1e300);
        if (frame.seconds < 0) throw w.fail("field \"seconds\" is negative");
      }
      out.push_back(std::move(frame));
    }
    return out;
  });
}

/// Writes poses.json exactly as docs/method.md §10 (keys in its order), atomically.
inline void write_poses(const std::string& path, const Puppet& puppet, const std::vector<PoseFrame>& frames) {
  using namespace io_detail;
  const Where where{path, ""};
  ordered_json doc;
  doc["frames"] = ordered_json::array();
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const PoseFrame& f = frames[i];
    const Where w = where.at("frame " + sq(f.image));
    ordered_json pose = pose_json<ordered_json>(puppet, f.pose, w);
    ordered_json j;
    j["image"] = f.image;
    j["parent"] = f.parent;
    j["scale"] = std::move(pose["scale"]);
    j["layers"] = std::move(pose["layers"]);
    j["energy"] = finite_for_writing(f.energy, w, "the energy");
    j["confidence"] = finite_for_writing(f.confidence, w, "the confidence");
    j["seconds"] = finite_for_writing(f.seconds, w, "the seconds");
    doc["frames"].push_back(j);
  }
  write_file_atomic(path, json_text(doc, path));
}

/// Reads POINTS.json for `--track` (docs/method.md §10): {"points": [{"layer": "head", "at": [x, y]}, ...]},
/// reference pixels inside the frame; at least one point.
inline std::vector<TrackPoint> read_track_points(const std::string& path, const Puppet& puppet) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPointsBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"points"}, where, "the top level");
    const json& points = required(doc, "points", where);
    if (!points.is_array()) throw where.fail("field \"points\" must be an array, not " + type_phrase(points));
    if (points.empty()) throw where.fail("no points (field \"points\" is empty)");
    std::vector<TrackPoint> out;
    for (std::size_t i = 0; i < points.size(); ++i) {
      const Where w = where.at("points[" + std::to_string(i) + "]");
      check_object(points[i], {"layer", "at"}, w, "a point");
      TrackPoint t;
      const std::string name = get_string(required(points[i], "layer", w), "layer", w);
      t.layer = puppet.find_layer(name);
      if (t.layer < 0) throw w.fail("unknown layer " + sq(name));
      t.at = get_point(required(points[i], "at", w), "field \"at\"", w, std::numeric_limits<double>::max());
      if (!(t.at.x() >= -0.5 && t.at.y() >= -0.5 && t.at.x() <= puppet.width - 0.5 && t.at.y() <= puppet.height - 0.5))
        throw w.fail("point " + point_text(t.at) + " is outside the " + std::to_string(puppet.width) + "x" +
                     std::to_string(puppet.height) + " reference frame");
      out.push_back(t);
    }
    return out;
  });
}

/// Writes tracks.json (docs/method.md §10): {"frames": [{"image": ..., "points": [[x, y], ...]}]}, atomically.
inline void write_tracks(const std::string& path, const std::vector<TrackFrame>& frames) {
  using namespace io_detail;
  const Where where{path, ""};
  ordered_json doc;
  doc["frames"] = ordered_json::array();
  for (const TrackFrame& f : frames) {
    const Where w = where.at("frame " + sq(f.image));
    ordered_json j;
    j["image"] = f.image;
    j["points"] = ordered_json::array();
    for (const Vec2d& p : f.points)
      j["points"].push_back({finite_for_writing(p.x(), w, "a point"), finite_for_writing(p.y(), w, "a point")});
    doc["frames"].push_back(j);
  }
  write_file_atomic(path, json_text(doc, path));
}

/// Reads tracks.json as written by write_tracks().
inline std::vector<TrackFrame> read_tracks(const std::string& path) {
  using namespace io_detail;
  const json doc = parse_json_file(path, kMaxPosesBytes);
  return with_json_errors(path, [&] {
    const Where where{path, ""};
    check_object(doc, {"frames"}, where, "the top level");
    const json& frames = required(doc, "frames", where);
    if (!frames.is_array()) throw where.fail("field \"frames\" must be an array, not " + type_phrase(frames));
    std::vector<TrackFrame> out;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const Where w = where.at("frames[" + std::to_string(i) + "]");
      check_object(frames[i], {"image", "points"}, w, "a frame");
      TrackFrame t;
      t.image = get_string(required(frames[i], "image", w), "image", w);
      const json& pts = required(frames[i], "points", w);
      if (!pts.is_array()) throw w.fail("field \"points\" must be an array, not " + type_phrase(pts));
      for (std::size_t k = 0; k < pts.size(); ++k)
        t.points.push_back(get_point(pts[k], "points[" + std::to_string(k) + "]", w));
      out.push_back(std::move(t));
    }
    return out;
  });
}

}  // namespace lpuppet
