"""How an episode is scored: leaderboard 2.0's rules (leaderboard), the route's monitor
(route_monitor: progress, wrong turns, endings), one episode's score (episode_scorer), and
sdv-1's scoring with the statistics every suite reports (sdv1: Wilson intervals, km per
infraction)."""
