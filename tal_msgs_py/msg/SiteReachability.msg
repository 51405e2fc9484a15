# Abort readiness (abort mode boundaries): which landing sites are reachable from the
# current state if an engine failed now. Parallel arrays, one entry per site.
std_msgs/Header header
float64 t_s                     # simulation time of the state the evaluation was made from [s]
string[] site_ids
bool[] reachable
float64[] cost                  # score_total of the readiness plan (NaN if not reachable)
string[] reason                 # empty if reachable
string source                   # "readiness": planned in flight from the state of t_s; "table": the
                                # warm-start table's verdicts for that state (tal_planner.abort_table)
