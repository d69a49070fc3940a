<?xml version="1.0"?>
<package format="2">
  <name>wslip_drake</name>
  <version>0.1.0</version>
  <description>Nezha-like wheeled-bipedal robot model for wslip_drake.</description>
  <maintainer email="wslip-drake@example.invalid">wslip_drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
