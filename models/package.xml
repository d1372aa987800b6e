<?xml version="1.0"?>
<package format="2">
  <name>projservo_models</name>
  <version>0.1.0</version>
  <description>Arm, tool and stereo-rig models of projservo_drake.</description>
  <maintainer email="dev@projservo.invalid">projservo_drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
