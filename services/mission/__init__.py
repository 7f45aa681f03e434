"""mission: the thesis's "search and rescue" task (§3.4.3.3) as a phase machine; `mission.Mission`."""
