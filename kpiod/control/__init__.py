"""kpiod.control"""
