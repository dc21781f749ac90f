"""kpiod.io"""
