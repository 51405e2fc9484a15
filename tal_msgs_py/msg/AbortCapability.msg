# Abort capability along the ascent (tal_planner.capability): per landing site, whether a TAL is
# reachable now and its TAL window in failure time. Windows are predicted before flight (the
# shipped warm-start table's verdicts every 10 s of the nominal ascent) and moved in flight by
# every abort-readiness verdict. Parallel arrays, one entry per site. Published after every
# readiness round and at activation (transient_local: a late subscriber gets the latest).
std_msgs/Header header
float64 t_s                          # sim time of the newest readiness state this is for [s]
string[] site_ids
bool[] reachable_now                 # the latest readiness verdict (a plan, or an infeasibility proof)
float64[] verdict_t_s                # state time of that verdict; NaN: none yet (prediction only) [s]
float64[] cost_now                   # Eq. 7.1 of that plan; NaN if not reachable
float64[] window_open_s              # the window holding t_s, else the next one: failure-time interval [s]; NaN: none left
float64[] window_open_uncertainty_s  # half the bracket of that edge [s]
float64[] window_close_s             # 386.988 = open to the end of the second stage
float64[] window_close_uncertainty_s
float64[] time_to_close_s            # window_close_s - t_s: failure time to spare [s]
float64[] downrange_miss_km          # unreachable now: where its closest reachable TAEM point lies along the track, + long of the site [km]; NaN if reachable
float64[] crossrange_miss_km         # ... across it, + left [km]
string[] binding                     # unreachable now: "downrange short" | "downrange long" | "crossrange"; "" if reachable
# Reach margins of a site reachable now (tal_planner.reach): how far the site could move along the
# failure's ground track (past it: long; before it: short) and across it (left, right) and stay
# reachable, measured on board from a nominal state in idle time (`reach_period_s`), each a lower
# bound (a local optimum). NaN: not reachable now, or none yet.
float64[] margin_t_s                 # state time the margins were measured at [s]
float64[] downrange_spare_long_km
float64[] downrange_spare_short_km
float64[] crossrange_spare_left_km
float64[] crossrange_spare_right_km
string[] margin_limits               # the margins stopped by the measure, not the vehicle: "" or e.g.
                                     # "left: model domain (lat <= 60 deg); long: quarter circle" (at least that)
