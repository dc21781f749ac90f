"""kpiod.sim"""
