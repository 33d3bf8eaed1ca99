// Test scenes with known ground truth: photographs from Debian's opencv-doc package warped
// through known homographies into 848 x 800 frames (the paper's camera) and degraded.
#ifndef IAMRI_TESTS_SCENE_H_
#define IAMRI_TESTS_SCENE_H_

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace iamri::testing {

// The paper's camera frame size (Table 1).
inline const cv::Size kFrameSize(848, 800);

// Reads a photograph of the opencv-doc data folder as 8-bit gray; fails the calling test with
// a hint to run scripts/fetch-data.sh when it is missing.
cv::Mat LoadPhoto(const std::string& name);

// Homography that scales the template by `scale`, rotates it by `degrees` about its centre,
// tilts it by `tilt` (projective h31 of the normalised template) and centres it at `center`.
cv::Matx33d PlaceTemplate(cv::Size template_size, double scale, double degrees, double tilt,
                          cv::Point2d center);

// A frame of kFrameSize: `background` resized to fill it, with `object` pasted through each
// homography (bilinear, the object's own pixels only).
cv::Mat ComposeScene(const cv::Mat& background, const cv::Mat& object,
                     const std::vector<cv::Matx33d>& placements);

// Multiplies the frame by a strongly non-uniform light field: a left-to-right gradient from
// gain `dark_gain` to `bright_gain` plus a spotlight, clipped to [0, 255].
cv::Mat ApplyLightField(const cv::Mat& frame, double dark_gain, double bright_gain);

// Gaussian blur with the given sigma, then zero-mean Gaussian noise (fixed seed).
cv::Mat BlurAndNoise(const cv::Mat& frame, double blur_sigma, double noise_sigma, uint64_t seed);

// Linear motion blur: the mean of `length_px` pixels along a line at `degrees` (a camera or
// module moving during the exposure).
cv::Mat MotionBlur(const cv::Mat& frame, int length_px, double degrees);

// Rotation about x by `tilt_x_deg`, then about y by `tilt_y_deg`, then about z (the optical
// axis) by `roll_deg`.
cv::Matx33d RotationXYZ(double tilt_x_deg, double tilt_y_deg, double roll_deg);

// Template pixels -> frame pixels of a template of `template_size` showing a flat face of
// `face_mm` (width, height) at pose (rotation, translation_mm) before the pinhole camera
// `camera` (3 x 3, no distortion). The face frame as issue 12 defines it, stated here
// independently of core: origin at the template image's centre, x along columns, y along rows,
// the template's pixels tiling the face edge to edge.
cv::Matx33d PoseHomography(const cv::Matx33d& camera, const cv::Matx33d& rotation,
                           const cv::Vec3d& translation_mm, cv::Size template_size,
                           cv::Size2d face_mm);

// The template rectangle mapped through `h` and its centroid.
std::vector<cv::Point2d> TrueOutline(cv::Size template_size, const cv::Matx33d& h);
cv::Point2d TrueCenter(cv::Size template_size, const cv::Matx33d& h);

}  // namespace iamri::testing

#endif  // IAMRI_TESTS_SCENE_H_
