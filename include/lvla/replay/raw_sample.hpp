// Raw-sample replay entries: what experience replay (ER) and the "raw data replay" ablation of
// LifelongVLA Table 3 store instead of the prefix cache of eq. 8: the camera images, the
// instruction token ids, the state and the action chunk of one sample.
//
// Replaying such an entry re-encodes its images and instruction with the current model (the cost
// the prefix cache avoids). This header holds the data and its byte count only; it does no
// image processing or tokenisation.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief An 8-bit RGB image, (height, width, 3) row-major, channels last.
struct RgbImage {
  Index height = 0;
  Index width = 0;
  std::vector<std::uint8_t> pixels;  ///< (height * width * 3) HWC

  /// \brief Payload bytes: height * width * 3.
  std::size_t bytes() const { return pixels.size(); }
};

/// \brief A zero image of (height, width, 3); both dimensions > 0.
inline RgbImage make_rgb_image(Index height, Index width) {
  LVLA_CHECK(height > 0 && width > 0, "make_rgb_image: height and width must be > 0, got (", height,
             ", ", width, ")");
  RgbImage im;
  im.height = height;
  im.width = width;
  im.pixels.assign(static_cast<std::size_t>(height * width * 3), 0);
  return im;
}

/// \brief The shape of a raw-sample entry; every entry of one buffer has the same. The
/// instruction length is not part of it (instructions vary in length; the tokenizer pads).
struct RawSampleShape {
  Index cameras = 0;     ///< number of images
  Index height = 0;      ///< H of every image
  Index width = 0;       ///< W of every image
  Index state_dim = 0;   ///< Ds
  Index horizon = 0;     ///< H of the action chunk
  Index action_dim = 0;  ///< A

  bool operator==(const RawSampleShape& o) const {
    return cameras == o.cameras && height == o.height && width == o.width &&
           state_dim == o.state_dim && horizon == o.horizon && action_dim == o.action_dim;
  }
  bool operator!=(const RawSampleShape& o) const { return !(*this == o); }
  std::string to_string() const {
    return detail::cat("{", cameras, " x image (", height, ", ", width, ", 3), state (", state_dim,
                       "), actions (", horizon, ", ", action_dim, ")}");
  }
};

/// \brief One raw replay sample. `task_id` is bookkeeping only; the policy never sees it.
/// Build entries with make_raw_sample_entry(), which validates every shape.
template <class S>
struct RawSampleEntry {
  std::vector<RgbImage> images;              ///< (cameras) each (H, W, 3), all the same size
  std::vector<std::int32_t> instruction_ids;  ///< (L) token ids of the instruction
  Vec<S> state;                              ///< (Ds)
  Mat<S> actions;                            ///< (H, A)
  std::int64_t task_id = 0;
  /// (C) optional: the observation's frozen gate context (VlaPolicy::gate_context), a cache the
  /// learner keeps to spare the frozen prefix pass. Derived from the images: not payload (bytes()),
  /// not written to replay files, empty in a loaded entry.
  Vec<S> context;

  RawSampleShape shape() const {
    const Index h = images.empty() ? 0 : images.front().height;
    const Index w = images.empty() ? 0 : images.front().width;
    return RawSampleShape{static_cast<Index>(images.size()), h, w, state.size(), actions.rows(),
                          actions.cols()};
  }

  /// \brief Payload bytes a deployment stores: image pixels (1 byte each), instruction ids
  /// (4 bytes each), state and actions at sizeof(S) per value. Not counted: the task id,
  /// shape fields and container headers.
  std::size_t bytes() const {
    std::size_t total = 0;
    for (const RgbImage& im : images) total += im.bytes();
    return total + instruction_ids.size() * sizeof(std::int32_t) +
           sizeof(S) * static_cast<std::size_t>(state.size() + actions.size());
  }
};

/// \brief Builds a validated raw-sample entry.
/// \param images           at least one image; all (H, W, 3) of the same size with H*W*3 pixels
/// \param instruction_ids  token ids, each >= 0 (may be empty)
/// \param state            (Ds), Ds > 0
/// \param actions          (H, A), non-empty
/// \param task_id          >= 0
template <class S>
RawSampleEntry<S> make_raw_sample_entry(std::vector<RgbImage> images,
                                        std::vector<std::int32_t> instruction_ids,
                                        CVecRef<S> state, CRef<S> actions, std::int64_t task_id) {
  LVLA_CHECK(!images.empty(), "make_raw_sample_entry: images must hold at least one camera");
  for (std::size_t k = 0; k < images.size(); ++k) {
    const RgbImage& im = images[k];
    LVLA_CHECK(im.height > 0 && im.width > 0, "make_raw_sample_entry: image ", k,
               " must have height and width > 0, got (", im.height, ", ", im.width, ")");
    LVLA_CHECK(im.pixels.size() == static_cast<std::size_t>(im.height * im.width * 3),
               "make_raw_sample_entry: image ", k, " of (", im.height, ", ", im.width,
               ", 3) needs ", im.height * im.width * 3, " bytes, got ", im.pixels.size());
    LVLA_CHECK(im.height == images.front().height && im.width == images.front().width,
               "make_raw_sample_entry: image ", k, " is (", im.height, ", ", im.width,
               "), image 0 is (", images.front().height, ", ", images.front().width, ")");
  }
  for (std::size_t i = 0; i < instruction_ids.size(); ++i)
    LVLA_CHECK(instruction_ids[i] >= 0, "make_raw_sample_entry: instruction_ids[", i,
               "] must be >= 0, got ", instruction_ids[i]);
  LVLA_CHECK(state.size() > 0, "make_raw_sample_entry: state must be non-empty (Ds > 0)");
  LVLA_CHECK(actions.rows() > 0 && actions.cols() > 0,
             "make_raw_sample_entry: actions must be non-empty (H, A), got (", actions.rows(), ", ",
             actions.cols(), ")");
  for (Index i = 0; i < state.size(); ++i)
    LVLA_CHECK(std::isfinite(static_cast<double>(state(i))), "make_raw_sample_entry: state(", i,
               ") is not finite");
  for (Index i = 0; i < actions.rows(); ++i)
    for (Index j = 0; j < actions.cols(); ++j)
      LVLA_CHECK(std::isfinite(static_cast<double>(actions(i, j))), "make_raw_sample_entry: actions(",
                 i, ", ", j, ") is not finite");
  LVLA_CHECK(task_id >= 0, "make_raw_sample_entry: task_id must be >= 0, got ", task_id);
  RawSampleEntry<S> e;
  e.images = std::move(images);
  e.instruction_ids = std::move(instruction_ids);
  e.state = state;
  e.actions = actions;
  e.task_id = task_id;
  return e;
}

}  // namespace lvla
