"""Onboard stack for the robot's Tinker Board: CORE2 link, fusion, PMPC client, supervisor."""
