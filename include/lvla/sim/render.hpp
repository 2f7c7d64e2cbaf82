// Rollout rendering for people to watch: PNG frames (stb_image_write) and, when an ffmpeg
// executable is on PATH, an mp4 or GIF assembled from them.
//
// Frames are written atomically (lvla::write_file_atomic: temporary file, fsync, rename).
// Nothing here is needed for training; the policy consumes Observation images directly.
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <stb/stb_image_write.h>

#include "lvla/io/atomic_file.hpp"
#include "lvla/core/error.hpp"
#include "lvla/sim/camera.hpp"

namespace lvla {
namespace sim {

/// \brief Writes an (height, width, 3) uint8 RGB image to `path` as PNG (atomically).
/// \throws lvla::Error on a size mismatch or when the file cannot be written.
inline void write_png(const std::string& path, const std::uint8_t* rgb, int height, int width) {
  LVLA_CHECK(rgb != nullptr, "write_png: image data is null");
  LVLA_CHECK(height > 0 && width > 0, "write_png: image size must be positive, got ", height, " x ", width);
  std::string png;
  const auto sink = [](void* context, void* data, int size) {
    static_cast<std::string*>(context)->append(static_cast<const char*>(data), static_cast<std::size_t>(size));
  };
  LVLA_CHECK(stbi_write_png_to_func(sink, &png, width, height, 3, rgb, width * 3) != 0, "write_png: cannot encode a ",
             height, " x ", width, " image");
  write_file_atomic(path, png, "write_png");
}

/// \brief Writes a CameraFrame's RGB to `path` as PNG.
inline void write_png(const std::string& path, const CameraFrame& frame) {
  LVLA_CHECK(frame.rgb.size() == static_cast<std::size_t>(frame.height) * frame.width * 3,
             "write_png: frame holds ", frame.rgb.size(), " bytes, expected ", frame.height, "x", frame.width, "x3");
  write_png(path, frame.rgb.data(), frame.height, frame.width);
}

/// \brief True when an `ffmpeg` executable is on PATH.
inline bool ffmpeg_available() { return std::system("command -v ffmpeg >/dev/null 2>&1") == 0; }

/// \brief Assembles `dir/frame_%05d.png` into `output` (an .mp4 or .gif) with ffmpeg at `fps`.
/// \return false (and writes nothing) when ffmpeg is not installed.
/// \throws lvla::Error when ffmpeg runs and fails.
inline bool encode_video(const std::string& dir, const std::string& output, int fps = 20) {
  LVLA_CHECK(fps > 0, "encode_video: fps must be > 0, got ", fps);
  LVLA_CHECK(dir.find('\'') == std::string::npos && output.find('\'') == std::string::npos,
             "encode_video: paths must not contain single quotes");
  if (!ffmpeg_available()) return false;
  const bool gif = output.size() >= 4 && output.substr(output.size() - 4) == ".gif";
  const std::string codec = gif ? "" : " -c:v libx264 -pix_fmt yuv420p";
  const std::string cmd = "ffmpeg -y -loglevel error -framerate " + std::to_string(fps) + " -i '" + dir +
                          "/frame_%05d.png'" + codec + " '" + output + "'";
  LVLA_CHECK(std::system(cmd.c_str()) == 0, "encode_video: ffmpeg failed: ", cmd);
  return true;
}

/// \brief File name of frame `index` inside a frame directory (frame_00000.png, ...).
inline std::string frame_file_name(int index) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "frame_%05d.png", index);
  return buf;
}

}  // namespace sim
}  // namespace lvla
