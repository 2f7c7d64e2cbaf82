// Training-time image augmentation of the kind pi0's training applies to its camera images
// (openpi: a random crop and small rotation, then colour jitter), scaled to our small images: a
// random shift of up to max_shift pixels (the image moved, the border filled by its edge pixels;
// at 32-64 px the pad-and-crop of small-image RL, in place of a 95 % crop), then brightness,
// contrast and saturation each scaled by a factor drawn from [1 - x, 1 + x]. Every camera of a
// sample gets its own draws from the caller's seeded Rng, so the same seed gives the same images.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "lvla/core/error.hpp"
#include "lvla/core/rng.hpp"
#include "lvla/core/tensor.hpp"

namespace lvla {

/// \brief What augment_images does; all zero (the default) is off.
struct ImageAugmentation {
  int max_shift = 0;        ///< pixels, each axis, uniformly in [-max_shift, max_shift]
  double brightness = 0.0;  ///< pixel values times U[1 - b, 1 + b]
  double contrast = 0.0;    ///< deviations from the image's mean grey times U[1 - c, 1 + c]
  double saturation = 0.0;  ///< deviations from each pixel's grey times U[1 - s, 1 + s]

  bool enabled() const { return max_shift > 0 || brightness > 0 || contrast > 0 || saturation > 0; }

  /// \brief The defaults of `--augment`: a shift of a sixteenth of the image (4 px at 64) and
  /// jitter of 0.2 each (openpi's pi0 training uses brightness 0.3, contrast 0.4, saturation 0.5
  /// on 224 px images; ours are smaller and carry fewer pixels per object).
  static ImageAugmentation standard(Index image_size) {
    ImageAugmentation a;
    a.max_shift = static_cast<int>(std::max<Index>(1, image_size / 16));
    a.brightness = a.contrast = a.saturation = 0.2;
    return a;
  }

  void validate(Index image_size) const {
    LVLA_CHECK(max_shift >= 0 && max_shift < image_size, "ImageAugmentation: max_shift must be in [0, ", image_size,
               ") for ", image_size, " px images, got ", max_shift);
    for (double v : {brightness, contrast, saturation})
      LVLA_CHECK(std::isfinite(v) && v >= 0.0 && v < 1.0, "ImageAugmentation: brightness, contrast and saturation "
                 "must be in [0, 1), got ", v);
  }
};

/// \brief Writes the augmented copy of `cameras` HWC RGB images of size x size bytes each from
/// `in` to `out` (which must not overlap it), drawing from `rng`.
/// \throws lvla::Error for a bad augmentation, size or null pointers.
inline void augment_images(const std::uint8_t* in, std::uint8_t* out, Index cameras, Index size,
                           const ImageAugmentation& aug, Rng& rng) {
  LVLA_CHECK(in != nullptr && out != nullptr && in != out, "augment_images: need distinct input and output images");
  LVLA_CHECK(cameras > 0 && size > 0, "augment_images: cameras and size must be > 0, got ", cameras, " and ", size);
  aug.validate(size);
  const Index per = size * size * 3;
  for (Index c = 0; c < cameras; ++c) {
    const std::uint8_t* src = in + c * per;
    std::uint8_t* dst = out + c * per;
    const Index dx = aug.max_shift > 0 ? static_cast<Index>(rng.uniform_int(2 * aug.max_shift + 1)) - aug.max_shift : 0;
    const Index dy = aug.max_shift > 0 ? static_cast<Index>(rng.uniform_int(2 * aug.max_shift + 1)) - aug.max_shift : 0;
    const double b = aug.brightness > 0 ? rng.uniform(1.0 - aug.brightness, 1.0 + aug.brightness) : 1.0;
    const double k = aug.contrast > 0 ? rng.uniform(1.0 - aug.contrast, 1.0 + aug.contrast) : 1.0;
    const double s = aug.saturation > 0 ? rng.uniform(1.0 - aug.saturation, 1.0 + aug.saturation) : 1.0;
    // shift: out(y, x) = in(clamp(y - dy), clamp(x - dx)); brightness at once
    std::vector<double> px(static_cast<std::size_t>(per));
    double grey_sum = 0;
    for (Index y = 0; y < size; ++y) {
      const Index sy = std::clamp<Index>(y - dy, 0, size - 1);
      for (Index x = 0; x < size; ++x) {
        const Index sx = std::clamp<Index>(x - dx, 0, size - 1);
        const std::uint8_t* p = src + (sy * size + sx) * 3;
        double* q = px.data() + (y * size + x) * 3;
        for (int ch = 0; ch < 3; ++ch) q[ch] = b * p[ch];
        grey_sum += 0.299 * q[0] + 0.587 * q[1] + 0.114 * q[2];
      }
    }
    const double mean_grey = grey_sum / static_cast<double>(size * size);
    for (Index i = 0; i < size * size; ++i) {
      double* q = px.data() + i * 3;
      const double grey = 0.299 * q[0] + 0.587 * q[1] + 0.114 * q[2];
      for (int ch = 0; ch < 3; ++ch) {
        const double saturated = grey + s * (q[ch] - grey);
        const double v = mean_grey + k * (saturated - mean_grey);
        dst[i * 3 + ch] = static_cast<std::uint8_t>(std::lround(std::clamp(v, 0.0, 255.0)));
      }
    }
  }
}

}  // namespace lvla
