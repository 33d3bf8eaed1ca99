#include "server/identifier_config.h"

#include "server/config_table.h"

namespace iamri::server {
namespace config_table {

// The rows of each options struct of core/ (config_table.h), every member once, named as in the
// proto.

template <>
struct Table<PyramidOptions> {
  using S = PyramidOptions;
  static constexpr Row<S> kRows[] = {
      {"scale_factor", &S::scale_factor},
      {"frame_rate_hz", &S::frame_rate_hz},
      {"mu", &S::mu},
      {"num_levels_override", &S::num_levels_override},
      {"min_levels", &S::min_levels},
      {"max_levels", &S::max_levels},
      {"min_level_side_px", &S::min_level_side_px},
      {"blur_sigma", &S::blur_sigma},
      {"max_base_side_px", &S::max_base_side_px},
      {"upsample_below_px", &S::upsample_below_px},
      {"max_upsampling", &S::max_upsampling},
  };
};

template <>
struct Table<AdaptiveFastOptions> {
  using S = AdaptiveFastOptions;
  static constexpr Row<S> kRows[] = {
      {"cell_size", &S::cell_size},
      {"arc_length", &S::arc_length},
      {"max_halvings", &S::max_halvings},
      {"min_threshold", &S::min_threshold},
      {"min_mean", &S::min_mean},
      {"max_corners_per_cell", &S::max_corners_per_cell},
      {"border_px", &S::border_px},
      {"orientation_radius", &S::orientation_radius},
      {"harris_block", &S::harris_block},
      {"harris_k", &S::harris_k},
  };
};

template <>
struct Table<QuadtreeOptions> {
  using S = QuadtreeOptions;
  static constexpr Row<S> kRows[] = {{"max_depth", &S::max_depth}};
};

template <>
struct Table<EnhancementOptions> {
  using S = EnhancementOptions;
  static constexpr Row<S> kRows[] = {
      {"enabled", &S::enabled},
      {"max_sparse_corners", &S::max_sparse_corners},
      {"only_under_budget", &S::only_under_budget},
      {"bright_threshold", &S::bright_threshold},
      {"dark_threshold", &S::dark_threshold},
      {"samples_per_line", &S::samples_per_line},
      {"clahe_clip_limit", &S::clahe_clip_limit},
      {"clahe_tiles", &S::clahe_tiles},
      {"min_node_side_px", &S::min_node_side_px},
  };
};

template <>
struct Table<DescriptorOptions> {
  using S = DescriptorOptions;
  static constexpr Row<S> kRows[] = {{"patch_size", &S::patch_size}};
};

template <>
struct Table<ExtractorOptions> {
  using S = ExtractorOptions;
  static constexpr Row<S> kRows[] = {
      {"num_features", &S::num_features},
      {"fine_features", &S::fine_features},
      {"pyramid", &ApplyNested<&S::pyramid>},
      {"fast", &ApplyNested<&S::fast>},
      {"quadtree", &ApplyNested<&S::quadtree>},
      {"enhancement", &ApplyNested<&S::enhancement>},
      // A field named "descriptor" would clash with protobuf's own descriptor() in C++.
      {"descriptor_options", &ApplyNested<&S::descriptor>},
  };
};

template <>
struct Table<TemplateViewsOptions> {
  using S = TemplateViewsOptions;
  static constexpr Row<S> kRows[] = {
      {"enabled", &S::enabled},
      {"tilts", &S::tilts},
      {"azimuth_step_deg", &S::azimuth_step_deg},
      {"features_per_view", &S::features_per_view},
      {"max_view_side_px", &S::max_view_side_px},
  };
};

template <>
struct Table<MatchingOptions> {
  using S = MatchingOptions;
  static constexpr Row<S> kRows[] = {
      {"min_distance_factor", &S::min_distance_factor},
      {"distance_floor", &S::distance_floor},
      {"max_distance", &S::max_distance},
  };
};

template <>
struct Table<RobustHomographyOptions> {
  using S = RobustHomographyOptions;
  static constexpr Row<S> kRows[] = {
      {"direction_bins", &S::direction_bins},
      {"vote_bin_fraction", &S::vote_bin_fraction},
      {"min_vote_bin_px", &S::min_vote_bin_px},
      {"agreement_tolerance_fraction", &S::agreement_tolerance_fraction},
      {"max_iterations", &S::max_iterations},
      {"inlier_threshold_px", &S::inlier_threshold_px},
      {"refine_rounds", &S::refine_rounds},
      {"min_inliers", &S::min_inliers},
      {"min_area_px2", &S::min_area_px2},
      {"max_side_scale", &S::max_side_scale},
      {"seed", &S::seed},
  };
};

template <>
struct Table<RefinementOptions> {
  using S = RefinementOptions;
  static constexpr Row<S> kRows[] = {
      {"enabled", &S::enabled},
      {"max_iterations", &S::max_iterations},
      {"epsilon", &S::epsilon},
      {"gauss_filter_size", &S::gauss_filter_size},
      {"high_pass_sigma_px", &S::high_pass_sigma_px},
      {"crop_margin_px", &S::crop_margin_px},
      {"max_template_pixels", &S::max_template_pixels},
      {"border_px", &S::border_px},
      {"coarse_levels", &S::coarse_levels},
      {"min_correlation", &S::min_correlation},
      {"drop_unverified", &S::drop_unverified},
      {"max_corner_shift_fraction", &S::max_corner_shift_fraction},
      {"judge_visible_part", &S::judge_visible_part},
      {"realign_below_visible_fraction", &S::realign_below_visible_fraction},
      {"occlusion_grid", &S::occlusion_grid},
      {"max_cell_disagreement", &S::max_cell_disagreement},
      {"occlusion_rounds", &S::occlusion_rounds},
      {"min_visible_fraction", &S::min_visible_fraction},
      {"min_visible_texture", &S::min_visible_texture},
      {"max_enclosed_disagreement", &S::max_enclosed_disagreement},
  };
};

template <>
struct Table<SecondLookOptions> {
  using S = SecondLookOptions;
  static constexpr Row<S> kRows[] = {
      {"enabled", &S::enabled},
      {"min_votes", &S::min_votes},
      {"scale_bin_octaves", &S::scale_bin_octaves},
      {"rotation_bin_degrees", &S::rotation_bin_degrees},
      {"position_bin_fraction", &S::position_bin_fraction},
      {"max_module_diameter_px", &S::max_module_diameter_px},
      {"examined_bins", &S::examined_bins},
      {"agreement_fraction", &S::agreement_fraction},
      {"max_candidates", &S::max_candidates},
      {"large_module_px", &S::large_module_px},
      {"large_module_min_score", &S::large_module_min_score},
      {"region_diameters", &S::region_diameters},
      {"target_diameter_px", &S::target_diameter_px},
      {"max_upsampling", &S::max_upsampling},
      {"small_module_px", &S::small_module_px},
      {"max_region_pixels", &S::max_region_pixels},
      {"level_tolerance", &S::level_tolerance},
      {"extraction", &ApplyNested<&S::extraction>},
  };
};

template <>
struct Table<TemplateIndexOptions> {
  using S = TemplateIndexOptions;
  static constexpr Row<S> kRows[] = {
      {"max_distance", &S::max_distance},       {"nearest_margin", &S::nearest_margin},
      {"competitor_margin", &S::competitor_margin}, {"min_votes", &S::min_votes},
      {"min_templates", &S::min_templates},
  };
};

template <>
struct Table<PoseOptions> {
  using S = PoseOptions;
  static constexpr Row<S> kRows[] = {
      {"ambiguity_ratio", &S::ambiguity_ratio},
      {"same_solution_deg", &S::same_solution_deg},
      {"refine_iterations", &S::refine_iterations},
  };
};

template <>
struct Table<LensOptions> {
  using S = LensOptions;
  static constexpr Row<S> kRows[] = {
      {"max_field_angle_deg", &S::max_field_angle_deg},
      {"outline_step_px", &S::outline_step_px},
      {"max_round_trip_px", &S::max_round_trip_px},
  };
};

template <>
struct Table<ModulePoseOptions> {
  using S = ModulePoseOptions;
  static constexpr Row<S> kRows[] = {
      {"max_face_reprojection_px", &S::max_face_reprojection_px},
      {"refine_iterations", &S::refine_iterations},
      {"look_for_faces", &S::look_for_faces},
      {"look_max_incidence_deg", &S::look_max_incidence_deg},
      {"look_min_width_px", &S::look_min_width_px},
      {"realign_faces", &S::realign_faces},
      {"realign_high_pass_sigma_px", &S::realign_high_pass_sigma_px},
      {"realign_border_px", &S::realign_border_px},
      {"fit_point_area_px", &S::fit_point_area_px},
  };
};

template <>
struct Table<IdentifierOptions> {
  using S = IdentifierOptions;
  static constexpr Row<S> kRows[] = {
      {"frame", &ApplyNested<&S::frame>},
      {"templates", &ApplyNested<&S::templates>},
      {"template_views", &ApplyNested<&S::template_views>},
      {"matching", &ApplyNested<&S::matching>},
      {"ransac", &ApplyNested<&S::ransac>},
      {"refinement", &ApplyNested<&S::refinement>},
      {"second_look", &ApplyNested<&S::second_look>},
      {"index", &ApplyNested<&S::index>},
      {"pose", &ApplyNested<&S::pose>},
      {"lens", &ApplyNested<&S::lens>},
      {"module_pose", &ApplyNested<&S::module_pose>},
      {"max_instances", &S::max_instances},
      {"duplicate_iou", &S::duplicate_iou},
      {"unverified_min_inliers", &S::unverified_min_inliers},
      {"min_template_features", &S::min_template_features},
      {"score_inlier_scale", &S::score_inlier_scale},
  };
};

}  // namespace config_table

absl::Status ApplyIdentifierConfig(const v1::IdentifierOptions& config,
                                   IdentifierOptions* options) {
  return config_table::ApplyBlock(config, "identifier", options);
}

}  // namespace iamri::server
