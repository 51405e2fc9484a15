# A re-plan request from the vehicle for its active failure. The planner plans from its latest
# vehicle state at or after t_request_s: a full abort re-plan in the abort ascent, from the
# orbiter in the OMS phase, an entry-only re-plan in the glide.
std_msgs/Header header          # stamp = ROS (sim) time of the request
float64 t_request_s             # simulation time of the state to re-plan from [s]
uint32 failure_id               # the active failure the re-plan belongs to
# The lift and drag the vehicle has measured in the glide (sensed accelerations over the
# planner's model at the navigated state): (rho CL)/(rho CL)_model and (rho CD)/(rho CD)_model.
# An entry re-plan is planned with them. 0 = not measured (the nominal model).
float64 lift_scale
float64 drag_scale
